"""The training driver behind `multihyrl train`: progress bar, checkpoints, resume, curves.

Output folder layout:
    agent.npz, agent.json     the trained agent (checkpoint format of `checkpoint.py`)
    curve.csv, curve.png      one row per PPO update (steps, return, reached fraction, losses, ...)
    checkpoint/run.{npz,json} the whole training state, written every `checkpoint_every`
                              updates, on Ctrl-C and on SIGTERM/SIGHUP (`kill PID`); `--resume`
                              continues from it bit-for-bit
    snapshots/agent-uNNNNN.npz the agent after update NNNNN, every `snapshot_every` updates
                              (0: none); candidates for model selection (`multihyrl select`)

Stopping: Ctrl-C (KeyboardInterrupt) abandons the update in flight; SIGTERM and SIGHUP let it
finish. Either way the checkpoint and curve.csv are written for the same last completed update
(curve.csv first, then the checkpoint, each replaced atomically), so a resumed run repeats the
uninterrupted one row for row. SIGTERM/SIGHUP then raise `TrainingInterrupted`.
"""

from __future__ import annotations

import csv
import json
import signal
import threading
import time
from pathlib import Path

import jax
import numpy as np

from ..errors import CheckpointError, TrainingInterrupted
from .checkpoint import has_run, load_run, save_agent, save_run
from .ppo import PPOConfig, Task, make_train

CURVE_FIELDS = ["update", "steps", "wall_s", "env_steps_per_s", "episodes", "mean_return", "mean_length",
                "reached_fraction", "touched_fraction", "policy_loss", "value_loss", "entropy", "approx_kl",
                "clip_fraction", "explained_variance", "std"]


def _write_curve(path: Path, rows: list[dict]) -> None:
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CURVE_FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    tmp.replace(path)


def read_curve(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path) as f:
        return [{k: int(float(v)) if k in ("update", "steps") else float(v) for k, v in row.items()}
                for row in csv.DictReader(f)]


def plot_curve(rows: list[dict], out: Path, title: str) -> None:
    from ..plots import _pyplot, save_figure

    if not rows:
        return
    plt = _pyplot()
    steps = np.array([r["steps"] for r in rows]) / 1e6
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    axes[0].plot(steps, [r["mean_return"] for r in rows])
    axes[0].set(xlabel="env steps (M)", ylabel="mean episode return", title=title)
    axes[1].plot(steps, [r["reached_fraction"] for r in rows], label="reached p*")
    axes[1].plot(steps, [r["touched_fraction"] for r in rows], label="touched obstacle")
    axes[1].set(xlabel="env steps (M)", ylabel="fraction of episodes", ylim=(-0.02, 1.02))
    axes[1].legend()
    axes[2].plot(steps, [r["value_loss"] for r in rows], label="value loss")
    axes[2].plot(steps, [r["std"] for r in rows], label="policy std")
    axes[2].set(xlabel="env steps (M)", yscale="log")
    axes[2].legend()
    for ax in axes:
        ax.grid(alpha=0.3)
    save_figure(fig, out, dpi=100)


class _StopSignals:
    """SIGTERM and SIGHUP, while training, only note that a stop was asked for; the loop reads
    `signum` at the end of each update. Installed from the main thread only; a signal that is
    ignored (SIGHUP under `nohup`) stays ignored. The previous handlers come back on exit."""

    NAMES = ("SIGTERM", "SIGHUP")

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict = {}

    def _handle(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum

    def __enter__(self) -> "_StopSignals":
        if threading.current_thread() is threading.main_thread():
            for name in self.NAMES:
                sig = getattr(signal, name, None)
                if sig is None or signal.getsignal(sig) is signal.SIG_IGN:
                    continue
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, signal.SIG_DFL if previous is None else previous)
        self._previous.clear()


def run_training(cfg: PPOConfig, seed: int, out: str | Path, *, resume: bool = False, checkpoint_every: int = 10,
                 snapshot_every: int = 0, task: Task | None = None, init_from=None, name: str = "normal",
                 command: str = "", progress: bool = True, extra_meta: dict | None = None) -> Path:
    """Train with PPO, writing the output folder described in the module docstring.

    Raises `TrainingInterrupted` after SIGTERM/SIGHUP and re-raises KeyboardInterrupt, both once
    the checkpoint of the last completed update is written.
    """
    from tqdm import tqdm

    out = Path(out)
    ckpt = out / "checkpoint"
    init, update, _ = make_train(cfg, task, init_from)
    update = jax.jit(update)
    key = jax.random.PRNGKey(seed)
    rows: list[dict] = []
    run_meta = {"config": json.loads(json.dumps(cfg.to_dict())), "seed": seed, "name": name}
    if has_run(ckpt):
        if not resume:
            raise CheckpointError(f"'{out}' already holds a training run; pass --resume to continue it "
                                  f"or choose another --out")
        # only the structure, shapes and dtypes of a fresh Runner: running `init` costs seconds
        runner, info = load_run(ckpt, jax.eval_shape(init, key))
        # a resumed run may be extended (--steps larger); everything else must match
        same = lambda c: {k: v for k, v in (c or {}).items() if k != "total_steps"}  # noqa: E731
        if same(info.get("config")) != same(run_meta["config"]):
            raise CheckpointError(f"cannot resume '{out}': its PPO config differs from this command's "
                                  f"(only --steps may change)")
        for key in ("seed", "name"):
            if info.get(key) != run_meta[key]:
                raise CheckpointError(f"cannot resume '{out}': its {key} differs from this command's "
                                      f"({info.get(key)!r} vs {run_meta[key]!r})")
        # curve.csv is written before the checkpoint, so it may run ahead (rows dropped here and
        # recomputed identically) but never behind
        rows = [r for r in read_curve(out / "curve.csv") if r["update"] <= int(runner.update)]
        if [r["update"] for r in rows] != list(range(1, int(runner.update) + 1)):
            raise CheckpointError(f"cannot resume '{out}': the checkpoint is at update {int(runner.update)} but "
                                  f"curve.csv does not hold updates 1-{int(runner.update)} "
                                  f"(a checkpoint from a version that wrote them apart?)")
    elif resume:
        raise CheckpointError(f"nothing to resume in '{out}' (no checkpoint/run.json)")
    else:
        runner = init(key)
    out.mkdir(parents=True, exist_ok=True)
    start = int(runner.update)
    wall0 = rows[-1]["wall_s"] if rows else 0.0

    def meta() -> dict:
        return {"name": name, "seed": seed, "steps": int(runner.update) * cfg.rollout_size,
                "updates": int(runner.update), "ppo_config": run_meta["config"], "command": command,
                **(extra_meta or {})}

    def checkpoint() -> int:
        """curve.csv then the run checkpoint, both for `runner`'s update; returns that update."""
        done = int(runner.update)
        kept = [r for r in rows if r["update"] <= done]
        _write_curve(out / "curve.csv", kept)
        save_run(ckpt, runner, **run_meta, update=done)
        plot_curve(kept, out / "curve.png", f"{name} (seed {seed})")
        return done

    bar = tqdm(total=cfg.n_updates * cfg.rollout_size, initial=start * cfg.rollout_size, unit="step",
               unit_scale=True, disable=not progress, desc=f"train {name}", dynamic_ncols=True)
    t_last = time.perf_counter()
    stop = _StopSignals()
    try:
        with stop:
            for u in range(start, cfg.n_updates):
                # `runner` stays the last completed update until its curve row is in `rows`:
                # whatever interrupts this block, checkpoint() saves a state and a curve that agree
                new_runner, metrics = update(runner)
                metrics = {k: float(v) for k, v in jax.device_get(metrics).items()}
                now = time.perf_counter()
                dt, t_last = now - t_last, now
                wall0 += dt
                rows.append({"update": u + 1, "steps": (u + 1) * cfg.rollout_size, "wall_s": round(wall0, 3),
                             "env_steps_per_s": cfg.rollout_size / dt, **{k: metrics[k] for k in CURVE_FIELDS[4:]}})
                runner = new_runner
                bar.update(cfg.rollout_size)
                bar.set_postfix(sps=f"{cfg.rollout_size / dt:,.0f}", ret=f"{metrics['mean_return']:.1f}",
                                reached=f"{metrics['reached_fraction']:.2f}")
                if not progress:  # one log line per update instead of the bar
                    print(f"update {u + 1}/{cfg.n_updates} steps {(u + 1) * cfg.rollout_size} "
                          f"sps {cfg.rollout_size / dt:.0f} return {metrics['mean_return']:.2f} "
                          f"reached {metrics['reached_fraction']:.3f} touched {metrics['touched_fraction']:.3f}",
                          flush=True)
                if snapshot_every and (u + 1) % snapshot_every == 0:
                    save_agent(out / "snapshots" / f"agent-u{u + 1:05d}.npz", runner.params, cfg.network,
                               **meta(), snapshot_of=str(out))
                saved = (u + 1) % checkpoint_every == 0
                if saved:
                    checkpoint()
                if stop.signum is not None and u + 1 < cfg.n_updates:
                    done = u + 1 if saved else checkpoint()
                    bar.close()
                    raise TrainingInterrupted(
                        f"stopped by {signal.Signals(stop.signum).name} after update {done} of {cfg.n_updates}; "
                        f"checkpoint in {ckpt}; continue with --resume", stop.signum)
            # a stop asked for during the last update: the run is complete, finish it
            bar.close()
            checkpoint()
            return save_agent(out / "agent.npz", runner.params, cfg.network, **meta())
    except TrainingInterrupted:
        raise
    except KeyboardInterrupt:
        done = checkpoint()
        bar.close()
        print(f"\ninterrupted: checkpoint saved at update {done}; continue with --resume", flush=True)
        raise
    except Exception:
        # e.g. the progress output failing on a terminal that hung up: keep the completed updates
        try:
            if int(runner.update) > start:
                checkpoint()
            bar.close()
        except Exception:  # noqa: BLE001 - the original error is the one to report
            pass
        raise
