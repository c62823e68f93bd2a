"""`multihyrl reproduce --seeds K,...`: the seed study, the pi stages of the chain at several training seeds.

A study folder holds one `reproduce` run folder per training seed, `OUT/seed-K/`, each with the same
configuration but `training_seed = K` (pi_0's PPO seed `seed + 2K`, pi_1's `seed + 2K + 1`; the fine-tunes'
seeds follow them) and the same upstream (`ReproduceConfig.upstream`: by default the shipped normal
agent, critical points and sets, copied, so that the PPO seed of pi_q is the one thing that varies).

The trainings run as a queue, seed after seed in the order given, the two pi_q of a seed side by side
(one per core, `side_by_side`); every training is resumable, so a study stopped and started again,
in the same session or a later one, ends where one uninterrupted run would. The folder is locked while
a study writes it (`files.folder_lock`). `study_status` reads what is done, running and left.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

from .errors import MultiHyRLError
from .files import folder_lock, lock_holder
from .reproduce import STAGES, ReproduceConfig, pi_seeds, reproduce, upstream_of


def seed_dir(out: str | Path, seed: int) -> Path:
    """The run folder of training seed `seed` in study folder `out`."""
    return Path(out) / f"seed-{seed}"


def seed_config(cfg: ReproduceConfig, seed: int, upstream: str | None = None) -> ReproduceConfig:
    """One seed's `reproduce` configuration: the study's, with `training_seed = seed`, no `seeds`, the
    study's upstream spelled out (`upstream`, default `upstream_of(cfg)`), and the experiments of the
    study's headline numbers (not Fig. 3, which shows the normal agent only, nor `pi_curve`). The `compare`
    agents (the references) are evaluated with the first seed only: they do not depend on the training seed."""
    x = cfg.experiments
    experiments = dataclasses.replace(x, fig3=False, pi_curve=dataclasses.replace(x.pi_curve, n_layouts=0),
                                      compare=x.compare if seed == cfg.seeds[0] else ())
    return dataclasses.replace(cfg, seeds=(), training_seed=seed, upstream=upstream or upstream_of(cfg),
                               experiments=experiments)


def _check(cfg: ReproduceConfig) -> None:
    if not cfg.seeds:
        raise MultiHyRLError("a seed study needs training seeds (--seeds, e.g. 0-4)")
    if len(set(cfg.seeds)) != len(cfg.seeds) or min(cfg.seeds) < 0:
        raise MultiHyRLError(f"--seeds: distinct seeds >= 0 expected, got {list(cfg.seeds)}")
    if cfg.pi_seeds != 1:
        raise MultiHyRLError("a seed study trains one pair per training seed: pi_seeds must be 1")


def run_study(out: str | Path, cfg: ReproduceConfig, *, progress: bool = True, log=print) -> dict:
    """Every seed of `cfg.seeds`, in order: its chain in `seed_dir` (upstream copied, pi_0 and pi_1 trained
    side by side, then the experiments), then the study's report (`study_report.write_study_report`,
    rewritten after each seed). Returns {"report": path, "seeds": {seed: its `reproduce` result}}. Locked
    (`folder_lock`) while it runs."""

    _check(cfg)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    with folder_lock(out, "multihyrl reproduce --seeds"):
        (out / "study.json").write_text(json.dumps({"format": "multihyrl-study/1", "seeds": list(cfg.seeds),
                                                    "config": cfg.to_json()}, indent=1) + "\n")
        upstream = upstream_of(cfg)
        if upstream == "train":  # trained once, then copied into every seed's folder
            log(f"[study] the upstream (normal agent, critical points, sets) in {out / 'upstream'}")
            reproduce(out / "upstream", dataclasses.replace(cfg, seeds=(), upstream="train"), until="partition",
                      progress=progress, log=log)
            upstream = str(out / "upstream")
        for seed in cfg.seeds:
            log(f"[study] training seed {seed} ({cfg.seeds.index(seed) + 1} of {len(cfg.seeds)}) in "
                f"{seed_dir(out, seed)}")
            results[seed] = reproduce(seed_dir(out, seed), seed_config(cfg, seed, upstream), progress=progress,
                                      log=log)
            path = write_report(out, cfg)
            log(f"[study] seed {seed} done; wrote {path}")
    return {"report": str(path), "seeds": results}


def write_report(out: str | Path, cfg: ReproduceConfig) -> Path:
    """The study's report from its seeds' run folders (`study_report.write_study_report`), the references
    being the `compare` agents its first seed evaluated."""
    from .reproduce import compare_of
    from .study_report import write_study_report

    runs = {s: seed_dir(out, s) for s in cfg.seeds}
    return write_study_report(out, cfg, runs, compare_of(seed_config(cfg, cfg.seeds[0])))


# ----------------------------------------------------------------------------- status
@dataclass(frozen=True)
class TrainingStatus:
    """One training of the study: a pi_q base run or one of its fine-tunes."""

    seed: int
    part: str  # "pi0", "pi0/tune-1", ...
    state: str  # "done", "running", "stopped" (a checkpoint, no process), "left"
    updates_done: int
    updates: int
    seconds_per_update: float | None  # measured on this part's curve, None before its first update


def _curve_progress(here: Path) -> tuple[int, float | None]:
    """(last update in curve.csv, wall seconds per update over the curve) of a training folder."""
    from .learning.train import read_curve

    rows = read_curve(here / "curve.csv")
    if not rows:
        return 0, None
    return rows[-1]["update"], rows[-1]["wall_s"] / rows[-1]["update"]


def study_status(out: str | Path, cfg: ReproduceConfig) -> list[TrainingStatus]:
    """Every training of the study with its state, from the files in `out` (no process is asked)."""
    from .reproduce import Context, pi_dir

    out = Path(out)
    rows = []
    for seed in cfg.seeds:
        scfg = seed_config(cfg, seed)
        ctx = Context(scfg, seed_dir(out, seed), progress=False)
        for q in (0, 1):
            training = scfg.pi0 if q == 0 else scfg.pi1
            base = pi_dir(ctx, q, pi_seeds(scfg, q)[0])
            parts = [(f"pi{q}", base, training.ppo.n_updates)]
            parts += [(f"pi{q}/tune-{k + 1}", base / f"tune-{k + 1}",
                       training.ppo.replace(total_steps=t.steps).n_updates) for k, t in enumerate(training.fine_tunes)]
            for part, here, updates in parts:
                done, per_update = _curve_progress(here)
                finished = (here / "agent.npz").exists() and done >= updates
                rows.append(TrainingStatus(seed, part, "done" if finished else "stopped" if done else "left",
                                           done, updates, per_update))
    return _mark_running(rows, lock_holder(out) is not None and evaluating(out, cfg) is None)


def evaluating(out: str | Path, cfg: ReproduceConfig) -> tuple[int, str] | None:
    """(seed, stage) of the experiment a study is running (a stage folder of a seed holding `running.json`,
    `reproduce.run_stage`, that is not a training), or None. While it runs, no training does."""
    trainings = {s.name for s in STAGES if s.trains}
    for seed in cfg.seeds:
        for running in sorted(seed_dir(out, seed).glob("*/running.json")):
            if running.parent.name not in trainings:
                return seed, running.parent.name
    return None


def _mark_running(rows: list[TrainingStatus], running: bool) -> list[TrainingStatus]:
    """While a study holds the lock, the first unfinished part of each pi_q of the first unfinished
    seed is the one training; every other unfinished part waits ("left", or "stopped" with progress)."""
    out = []
    current = next((r.seed for r in rows if r.state != "done"), None)
    seen: set[tuple[int, str]] = set()
    for r in rows:
        q = r.part.split("/")[0]
        active = running and r.seed == current and r.state != "done" and (r.seed, q) not in seen
        if r.state != "done" and r.seed == current:
            seen.add((r.seed, q))
        state = r.state if r.state == "done" else "running" if active else "stopped" if r.updates_done else "left"
        out.append(dataclasses.replace(r, state=state))
    return out


def time_left(rows: list[TrainingStatus], side_by_side: int = 2) -> float | None:
    """Seconds left, estimated: every part's remaining updates at the seconds per update measured on
    the study's own curves (the mean over parts that have one), over `side_by_side` trainings at once."""
    rates = [r.seconds_per_update for r in rows if r.seconds_per_update]
    if not rates:
        return None
    rate = sum(rates) / len(rates)
    return sum((r.updates - r.updates_done) * rate for r in rows) / max(1, side_by_side)


def experiments_seconds(out: str | Path, cfg: ReproduceConfig) -> tuple[float, int] | None:
    """(seconds, seed) the experiments of one seed take, as measured on the study's last seed whose chain
    finished (its `provenance.json` written) other than the first (which also plays the `compare`
    references), or the first; None before any seed finished."""
    trainings = {s.name for s in STAGES if s.trains}
    finished = [seed for seed in cfg.seeds if (seed_dir(out, seed) / "provenance.json").exists()]
    if not finished:
        return None
    seed = ([s for s in finished if s != cfg.seeds[0]] or finished)[-1]
    seconds = 0.0
    for record in seed_dir(out, seed).glob("*/stage.json"):
        if record.parent.name not in trainings:
            seconds += float(json.loads(record.read_text()).get("seconds", 0.0))
    return seconds, seed


def format_status(out: str | Path, cfg: ReproduceConfig, rows: list[TrainingStatus]) -> str:
    """`reproduce --status`: a line per training and the time left."""
    holder = lock_holder(Path(out))
    lines = [f"study {out}: " + (f"running (pid {holder['pid']}, since {holder['started']})" if holder
                                 else "not running")]
    if holder and (now := evaluating(out, cfg)):
        lines.append(f"  seed {now[0]:<3} experiment '{now[1]}' running (the trainings wait for it)")
    for r in rows:
        lines.append(f"  seed {r.seed:<3} {r.part:<12} {r.state:<8} {r.updates_done:>4} / {r.updates} updates")
    done = sum(r.state == "done" for r in rows)
    side_by_side = cfg.side_by_side
    left = time_left(rows, side_by_side)
    lines.append(f"{done} of {len(rows)} trainings done; training time left "
                 + ("unknown (no update measured yet)" if left is None else
                    f"about {left / 3600:.1f} h at {side_by_side} side by side"))
    unfinished = [seed for seed in cfg.seeds if not (seed_dir(out, seed) / "provenance.json").exists()]
    if unfinished and (measured := experiments_seconds(out, cfg)):
        lines.append(f"experiments of {len(unfinished)} seed(s) left, one at a time: about "
                     f"{len(unfinished) * measured[0] / 3600:.1f} h (seed {measured[1]}'s took "
                     f"{measured[0] / 60:.0f} min)")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- shipping the seeds
def finished_seeds(out: str | Path, cfg: ReproduceConfig) -> list[int]:
    """The study's seeds whose pi stages both finished (their `stage.json` written)."""
    return [s for s in cfg.seeds if all((seed_dir(out, s) / f"pi{q}" / "stage.json").exists() for q in (0, 1))]


def ship_seeds(out: str | Path, cfg: ReproduceConfig, family: str, dest: str | Path | None = None) -> list[Path]:
    """Copy each finished seed's final pi_0 / pi_1 (agent, sidecar, every part's curve.csv, the base run's
    curve.png) to `dest/FAMILY/seed-K/piQ/` (default the package's `artifacts.SEEDS`), where `FAMILY@K` finds
    them. A seed whose pair is already shipped under another name (`artifacts.SEED_ZERO`) is checked against
    it instead: the same parameters, or an error."""
    import shutil

    from .artifacts import SEED_ZERO, SEEDS, agent_path
    from .learning.checkpoint import read_sidecar
    from .reproduce import Context, final_pi, pi_dir

    dest = Path(dest) if dest is not None else SEEDS
    written = []
    for seed in finished_seeds(out, cfg):
        scfg = seed_config(cfg, seed)
        ctx = Context(scfg, seed_dir(out, seed), progress=False)
        for q in (0, 1):
            final = final_pi(ctx, q, pi_seeds(scfg, q)[0])
            if seed == 0 and (name := SEED_ZERO.get(f"{family}.pi{q}")):
                ours, theirs = (read_sidecar(p)["params_sha256"] for p in (final / "agent.npz", agent_path(name)))
                if ours != theirs:
                    raise MultiHyRLError(f"seed 0's pi_{q} in '{out}' is not the shipped '{name}' (another CPU or "
                                         "code computes other bits: docs/NOTES.md)")
                continue
            here = dest / family / f"seed-{seed}" / f"pi{q}"
            here.mkdir(parents=True, exist_ok=True)
            for name in ("agent.npz", "agent.json"):
                shutil.copy2(final / name, here / name)
            base = pi_dir(ctx, q, pi_seeds(scfg, q)[0])
            shutil.copy2(base / "curve.png", here / "curve.png")
            for part in [base, *sorted(base.glob("tune-*"))]:
                shutil.copy2(part / "curve.csv", here / f"curve-{part.name if part != base else 'base'}.csv")
            written.append(here)
    return written
