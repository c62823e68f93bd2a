"""The training driver behind `multihyrl train`: progress bar, checkpoints, resume, curves.

Output folder layout:
    agent.npz, agent.json     the trained agent (checkpoint format of `checkpoint.py`)
    curve.csv, curve.png      one row per PPO update (steps, return, reached fraction, losses, ...)
    checkpoint/run.{npz,json} the whole training state, written every `checkpoint_every`
                              updates, on Ctrl-C and on SIGTERM/SIGHUP (`kill PID`); `--resume`
                              continues from it bit-for-bit
    snapshots/agent-uNNNNN.npz the agent after update NNNNN, every `snapshot_every` updates
                              (0: none); candidates for model selection (`multihyrl select`)

A K-seed run (`multi_seed`: K seeds vmapped in one jitted update) keeps the one checkpoint/ and
writes each seed's agent.*, curve.* and snapshots/ to OUT/seed-S/ instead.

Stopping: Ctrl-C (KeyboardInterrupt) abandons the update in flight; SIGTERM and SIGHUP let it
finish. Either way the checkpoint and curve.csv are written for the same last completed update
(curve.csv first, then the checkpoint, each replaced atomically), so a resumed run repeats the
uninterrupted one row for row. SIGTERM/SIGHUP then raise `TrainingInterrupted`.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from ..errors import CheckpointError, TrainingInterrupted
from ..figures import FIGURE_LOCK, pyplot, save_figure
from ..files import folder_lock
from .checkpoint import has_run, load_run, save_agent, save_run
from .ppo import PPOConfig, Task, make_train

BOOKKEEPING = ("update", "steps", "wall_s", "env_steps_per_s")
"""The curve's first columns, whatever is trained."""

PPO_METRICS = ("episodes", "mean_return", "mean_length", "reached_fraction", "touched_fraction", "policy_loss",
               "value_loss", "entropy", "approx_kl", "clip_fraction", "explained_variance", "std")


@dataclass(frozen=True)
class Trainer:
    """What `drive` runs: an `init(key) -> runner` and a jittable `update(runner) -> (runner,
    metrics)` (PureJaxRL style; the runner is a pytree with `params` and `update` fields), with
    how to describe, save and plot it. `ppo_trainer` makes the vehicle's; `multihyrl.adversary`
    makes the learned adversary's."""

    init: Callable
    update: Callable
    rollout_size: int  # env steps per update
    n_updates: int
    config: dict  # JSON: saved with the run, and compared on --resume (all but total_steps)
    save: Callable  # (path, params, **meta) -> Path of the saved model
    metrics: tuple[str, ...] = PPO_METRICS  # curve columns after BOOKKEEPING
    config_key: str = "ppo_config"  # the sidecar key the config is recorded under
    log_fields: tuple[str, ...] = ("mean_return", "reached_fraction", "touched_fraction")
    plot: Callable | None = None  # (rows, out, title); default: plot_curve
    stacked: bool = False  # K seeds in one runner, leaves with a leading seed axis (`multi_seed.vmapped`)


def ppo_trainer(cfg: PPOConfig, task: Task | None = None, init_from=None) -> Trainer:
    """The vehicle's PPO (`ppo.make_train`) as a `Trainer`; the saved model is an agent."""
    init, update, _ = make_train(cfg, task, init_from)
    return Trainer(init=init, update=update, rollout_size=cfg.rollout_size, n_updates=cfg.n_updates,
                   config=json.loads(json.dumps(cfg.to_dict())),
                   save=lambda path, params, **meta: save_agent(path, params, cfg.network, **meta))


def _short(metric: str) -> str:
    """A metric's name in the progress line: `mean_return` -> `return`, `reached_fraction` -> `reached`."""
    return metric.removeprefix("mean_").removesuffix("_fraction")


def _write_curve(path: Path, rows: list[dict], fields: list[str]) -> None:
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    tmp.replace(path)


def read_curve(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path) as f:
        return [{k: int(float(v)) if k in ("update", "steps") else float(v) for k, v in row.items()}
                for row in csv.DictReader(f)]


CURVE_REDRAW_SECONDS = 30.0
"""A periodic checkpoint redraws curve.png only if the last drawing is this old (seconds); the last
checkpoint of a run always does. A paper-budget update takes seconds, so its curves are current."""


def plot_curve(rows: list[dict], out: Path, title: str) -> None:

    if not rows:
        return
    plt = pyplot()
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


class StopSignals:
    """SIGTERM and SIGHUP, while training, only note that a stop was asked for; the loop reads
    `signum` at the end of each update. Installed from the main thread only; a signal that is
    ignored (SIGHUP under `nohup`) stays ignored. The previous handlers come back on exit.

    One instance may be shared by trainings that run side by side in threads (`drive(stop=...)`,
    `multihyrl reproduce`): the main thread enters it, and sets `signum` itself on Ctrl-C."""

    NAMES = ("SIGTERM", "SIGHUP")

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict = {}

    def _handle(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum

    def __enter__(self) -> "StopSignals":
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


def run_training(cfg: PPOConfig, seed: int, out: str | Path, *, task: Task | None = None, init_from=None,
                 **kwargs) -> Path:
    """Train the vehicle with PPO, writing the output folder described in the module docstring
    (`drive` has the keyword arguments)."""
    return drive(ppo_trainer(cfg, task, init_from), seed, out, **kwargs)


def drive(trainer: Trainer, seed, out: str | Path, *, command: str = "", **kwargs):
    """Run `trainer` from `seed` into `out` (the module docstring's folder): progress, curve,
    checkpoints, snapshots, resume. `out` is locked while it runs (`files.folder_lock`): a second
    training or `reproduce` on it is refused. Returns the saved model's path; for a K-seed trainer
    (`trainer.stacked`), `seed` is the tuple of seeds and the list of the K paths is returned.

    Raises `TrainingInterrupted` after SIGTERM/SIGHUP and re-raises KeyboardInterrupt, both once
    the checkpoint of the last completed update is written. `stop`: a `StopSignals` entered by
    the caller (a training run in a worker thread); by default the run installs its own.
    """
    with folder_lock(out, command or f"train {kwargs.get('name', 'normal')}"):
        return _drive(trainer, seed, out, command=command, **kwargs)


def _update_of(runner) -> int:
    """The updates a runner has done (a K-seed runner's seeds are all at the same one)."""
    return int(np.asarray(runner.update).flat[0])


def _drive(trainer: Trainer, seed, out: str | Path, *, resume: bool = False, checkpoint_every: int = 10,
           snapshot_every: int = 0, name: str = "normal", command: str = "", progress: bool = True,
           extra_meta: dict | None = None, stop: StopSignals | None = None):
    from tqdm import tqdm

    out = Path(out)
    ckpt = out / "checkpoint"
    init, update = trainer.init, jax.jit(trainer.update)
    fields = list(BOOKKEEPING + trainer.metrics)
    plot = trainer.plot or plot_curve
    n_updates, rollout = trainer.n_updates, trainer.rollout_size
    # a K-seed trainer (`multi_seed.vmapped`): its runner's leaves have a leading seed axis, seed
    # S's agent and curve go to OUT/seed-S; a single-seed one writes them to OUT itself
    seeds = tuple(int(s) for s in seed) if trainer.stacked else (seed,)
    folders = [out / f"seed-{s}" for s in seeds] if trainer.stacked else [out]
    key = jax.numpy.stack([jax.random.PRNGKey(s) for s in seeds]) if trainer.stacked else jax.random.PRNGKey(seed)
    seed_key = "seeds" if trainer.stacked else "seed"
    rows: list[list[dict]] = [[] for _ in folders]
    run_meta = {"config": trainer.config, seed_key: list(seeds) if trainer.stacked else seed, "name": name}
    if has_run(ckpt):
        if not resume:
            raise CheckpointError(f"'{out}' already holds a training run; pass --resume to continue it "
                                  f"or choose another --out")
        # only the structure, shapes and dtypes of a fresh Runner: running `init` costs seconds
        runner, info = load_run(ckpt, jax.eval_shape(init, key))
        # a resumed run may be extended (--steps larger); everything else must match
        same = lambda c: {k: v for k, v in (c or {}).items() if k != "total_steps"}  # noqa: E731
        if same(info.get("config")) != same(run_meta["config"]):
            raise CheckpointError(f"cannot resume '{out}': its config differs from this command's "
                                  f"(only --steps may change)")
        if _update_of(runner) > n_updates:
            raise CheckpointError(f"cannot resume '{out}': its checkpoint is at update {_update_of(runner)}, "
                                  f"past this command's {n_updates} updates (--steps may grow, not shrink)")
        for field in (seed_key, "name"):
            if info.get(field) != run_meta[field]:
                verb = "differ" if field == "seeds" else "differs"
                raise CheckpointError(f"cannot resume '{out}': its {field} {verb} from this command's "
                                      f"({info.get(field)!r} vs {run_meta[field]!r})")
        # curve.csv is written before the checkpoint, so it may run ahead (rows dropped here and
        # recomputed identically) but never behind
        done = _update_of(runner)
        for folder, kept in zip(folders, rows):
            kept.extend(r for r in read_curve(folder / "curve.csv") if r["update"] <= done)
            if [r["update"] for r in kept] != list(range(1, done + 1)):
                raise CheckpointError(f"cannot resume '{out}': the checkpoint is at update {done} but "
                                      f"{(folder / 'curve.csv').relative_to(out)} does not hold updates 1-{done} "
                                      f"(a checkpoint from a version that wrote them apart?)")
    elif resume:
        raise CheckpointError(f"nothing to resume in '{out}' (no checkpoint/run.json)")
    else:
        runner = init(key)
    for folder in folders:
        folder.mkdir(parents=True, exist_ok=True)
    start = _update_of(runner)
    wall0 = rows[0][-1]["wall_s"] if rows[0] else 0.0

    def meta(i: int) -> dict:
        together = {"trained_with_seeds": list(seeds)} if trainer.stacked else {}
        return {"name": name, "seed": seeds[i], "steps": _update_of(runner) * rollout,
                "updates": _update_of(runner), trainer.config_key: run_meta["config"], "command": command,
                **together, **(extra_meta or {})}

    def params(i: int):
        """Seed i's parameters."""
        return jax.tree_util.tree_map(lambda x: x[i], runner.params) if trainer.stacked else runner.params

    def save_all(path: str, snapshot: bool = False) -> list[Path]:
        """Every seed's model as `FOLDER/path`, a snapshot's sidecar naming its run folder."""
        return [trainer.save(folder / path, params(i), **meta(i),
                             **({"snapshot_of": str(folder)} if snapshot else {})) for i, folder in enumerate(folders)]

    drawn = [-math.inf]  # when curve.png was last drawn (perf_counter)

    def checkpoint(last: bool = True) -> int:
        """curve.csv then the run checkpoint, both for `runner`'s update; returns that update. curve.png
        is redrawn at the run's last checkpoint (end, stop, error) and at a periodic one only when the
        last drawing is `CURVE_REDRAW_SECONDS` old (a tiny run would spend most of its time plotting)."""
        done = _update_of(runner)
        kept = [[r for r in seed_rows if r["update"] <= done] for seed_rows in rows]
        for folder, seed_kept in zip(folders, kept):
            _write_curve(folder / "curve.csv", seed_kept, fields)
        save_run(ckpt, runner, **run_meta, update=done)
        if last or time.perf_counter() - drawn[0] >= CURVE_REDRAW_SECONDS:
            with FIGURE_LOCK:  # trainings side by side draw their curves from two threads
                for folder, s, seed_kept in zip(folders, seeds, kept):
                    plot(seed_kept, folder / "curve.png", f"{name} (seed {s})")
            drawn[0] = time.perf_counter()
        return done

    label = name if not trainer.stacked else f"{name} x{len(seeds)} seeds"
    steps_per_update = rollout * len(seeds)  # of all seeds together
    bar = tqdm(total=n_updates * steps_per_update, initial=start * steps_per_update, unit="step",
               unit_scale=True, disable=not progress, desc=f"train {label}", dynamic_ncols=True)
    t_last = time.perf_counter()
    owns_stop = stop is None
    stop = stop or StopSignals()
    try:
        with stop if owns_stop else contextlib.nullcontext():
            for u in range(start, n_updates):
                # `runner` stays the last completed update until its curve row is in `rows`:
                # whatever interrupts this block, checkpoint() saves a state and a curve that agree
                new_runner, metrics = update(runner)
                metrics = jax.device_get(metrics)
                per_seed = [{k: float(v[i]) for k, v in metrics.items()} for i in range(len(seeds))] \
                    if trainer.stacked else [{k: float(v) for k, v in metrics.items()}]
                now = time.perf_counter()
                dt, t_last = now - t_last, now
                wall0 += dt
                for seed_rows, m in zip(rows, per_seed):
                    seed_rows.append({"update": u + 1, "steps": (u + 1) * rollout, "wall_s": round(wall0, 3),
                                      "env_steps_per_s": rollout / dt, **{k: m[k] for k in trainer.metrics}})
                runner = new_runner
                bar.update(steps_per_update)
                # a K-seed run shows the mean over its seeds
                shown = {_short(k): sum(m[k] for m in per_seed) / len(per_seed) for k in trainer.log_fields}
                bar.set_postfix(sps=f"{steps_per_update / dt:,.0f}", **{k: f"{v:.2f}" for k, v in shown.items()})
                if not progress:  # one log line per update instead of the bar
                    print(f"{label}: update {u + 1}/{n_updates} steps {(u + 1) * rollout} "
                          f"sps {steps_per_update / dt:.0f} " + " ".join(f"{k} {v:.3f}" for k, v in shown.items()),
                          flush=True)
                if snapshot_every and (u + 1) % snapshot_every == 0:
                    save_all(f"snapshots/agent-u{u + 1:05d}.npz", snapshot=True)
                saved = (u + 1) % checkpoint_every == 0
                if saved:
                    checkpoint(last=stop.signum is not None)
                if stop.signum is not None and u + 1 < n_updates:
                    done = u + 1 if saved else checkpoint()
                    bar.close()
                    raise TrainingInterrupted(
                        f"stopped by {signal.Signals(stop.signum).name} after update {done} of {n_updates}; "
                        f"checkpoint in {ckpt}; continue with --resume", stop.signum)
            # a stop asked for during the last update: the run is complete, finish it
            bar.close()
            checkpoint()
            paths = save_all("agent.npz")
            return paths if trainer.stacked else paths[0]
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
            if _update_of(runner) > start:
                checkpoint()
            bar.close()
        except Exception:  # noqa: BLE001 - the original error is the one to report
            pass
        raise
