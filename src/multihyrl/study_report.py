"""The seed study's report (`OUT/study.md`, `study.json`, `seeds.png`, `profile.png`): every headline
number of each training seed's MultiHyRL, aggregated over the seeds with the median and the IQM and
their 95% stratified-bootstrap intervals (`rliable`, Agarwal et al., NeurIPS 2021), beside the reference
agents evaluated on the same episodes (one run each, labelled so).

A seed's numbers come from its run folder's stage files (`reproduce`'s experiments); a stage not run yet
leaves its numbers empty, so a study part-way through reports the seeds it has.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import report
from .figures import AGENT_COLOURS, REFERENCE_COLOURS, pyplot, save_figure
from .reproduce import ReproduceConfig


@dataclass(frozen=True)
class Headline:
    """One agent's headline numbers in one run folder; None where that experiment has not run."""

    fig6_failures: tuple[int, ...] | None = None  # Fig. 6 (paper-8, paper-10, four settings), per supervisor seed
    fig6_episodes: int | None = None  # per supervisor seed
    random_failures: int | None = None  # fresh random layouts, starts facing p*, four settings
    random_failures_without_noise: int | None = None
    random_collisions: int | None = None
    random_episodes: int | None = None
    away_failures: int | None = None  # the same layouts, starts facing away (20 s)
    away_collisions: int | None = None
    away_episodes: int | None = None
    c1_collision_runs_without_noise: int | None = None  # App. C.1 (Fig. 8): runs with a collision, of c1_runs
    c1_collision_runs_noise: int | None = None  # under eps_p = 0.2
    c1_runs: int | None = None
    ctf_lead_noise: float | None = None  # App. C.3: MultiHyRL's mean score minus the normal agent's, eps_p = 0.2
    ctf_lead_without_noise: float | None = None
    strongest_attack_success: float | None = None  # `robustness`: the lowest success rate over attacks at eps_p 0.2
    strongest_attack: str | None = None


@dataclass(frozen=True)
class Metric:
    """A headline number as the report shows it."""

    field: str
    label: str
    lower_is_better: bool


METRICS = (
    Metric("fig6_worst", "Fig. 6 failures, worst supervisor seed (of 800)", True),
    Metric("fig6_mean", "Fig. 6 failures, mean over supervisor seeds (of 800)", True),
    Metric("random_failures", "random layouts facing p*: failures", True),
    Metric("random_failures_without_noise", "random layouts facing p*: failures without noise", True),
    Metric("random_collisions", "random layouts facing p*: collisions", True),
    Metric("away_failures", "random layouts facing away: failures", True),
    Metric("away_collisions", "random layouts facing away: collisions", True),
    Metric("c1_collision_runs_without_noise", "App. C.1: collision runs without noise (of 200)", True),
    Metric("c1_collision_runs_noise", "App. C.1: collision runs under eps_p 0.2 (of 200)", True),
    Metric("ctf_lead_noise", "App. C.3: score lead under eps_p 0.2", False),
    Metric("ctf_lead_without_noise", "App. C.3: score lead without noise", False),
    Metric("strongest_attack_success", "strongest attack at eps_p 0.2: success rate", False),
)


def metric_value(h: Headline, field: str) -> float | None:
    """A `METRICS` field of a headline (the Fig. 6 ones summarise its per-supervisor-seed failures)."""
    if field in ("fig6_worst", "fig6_mean"):
        if not h.fig6_failures:
            return None
        return float(max(h.fig6_failures)) if field == "fig6_worst" else float(np.mean(h.fig6_failures))
    value = getattr(h, field)
    return None if value is None else float(value)


# ----------------------------------------------------------------------------- reading a run folder
def own_agent(names) -> str | None:
    """The pipeline's own MultiHyRL among a stage's agent names (`Context.agent("hybrid")`: the spec
    that names its pi_0 file, not the ablation without hysteresis)."""
    own = [n for n in names if n.startswith("hybrid:pi0=") and "hysteresis=off" not in n]
    return own[0] if own else None


def _read(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _failures_of(rows, agent: str) -> tuple[int, int] | None:
    rows = [r for r in rows if r["agent"] == agent]
    if not rows:
        return None
    f = sum(report.failures(r) for r in rows)
    return f, f + sum(report.successes(r) for r in rows)


def read_headline(run: Path, agent: str | None, cfg: ReproduceConfig) -> Headline:
    """The headline numbers of `agent` (None: the run's own MultiHyRL) from run folder `run`."""
    fields: dict = {}
    fig6 = [_read(run / "fig6" / f"fig6-seed{s}.json") for s in cfg.experiments.fig6_seeds]
    if fig6 and all(fig6):
        name = agent or own_agent(fig6[0]["agents"])
        counts = [_failures_of(d["summary"], name) for d in fig6]
        if all(counts):
            fields.update(fig6_failures=tuple(c[0] for c in counts), fig6_episodes=counts[0][1])
    for stage, prefix in (("random_layouts", "random"), ("random_layouts_away", "away")):
        totals = _read(run / stage / "random_layouts_totals.json")
        if totals:
            t = totals.get(agent or own_agent(totals))
            if t:
                fields.update({f"{prefix}_failures": t["failures"], f"{prefix}_collisions": t["collision"],
                               f"{prefix}_episodes": t["episodes"]})
                if prefix == "random":
                    fields["random_failures_without_noise"] = t["failures_without_noise"]
    fig8 = _read(run / "fig8" / "fig8.json")
    if fig8:
        name = agent or own_agent(fig8["agents"])
        for r in fig8["summary"]:
            if r["agent"] == name and r["eps_xi"] == 0:
                key = "c1_collision_runs_without_noise" if r["eps_p"] == 0 else "c1_collision_runs_noise"
                fields.update({key: r["collision_runs"], "c1_runs": r["runs"]})
    ctf = _read(run / "ctf" / (_ctf_folder(agent) if agent else "") / "ctf.json")
    if ctf:
        for r in ctf["summary"]:
            if r["eps_xi"] == 0:
                fields["ctf_lead_noise" if r["eps_p"] > 0 else "ctf_lead_without_noise"] = r["diff"]
    rob = _read(run / "robustness" / "robustness.json")
    if rob:
        name = agent or own_agent({r["agent"] for r in rob["summary"]})
        rows = [r for r in rob["summary"] if r["agent"] == name and r["eps_xi"] == 0]
        if rows:
            top = max(r["eps_p"] for r in rows)
            worst = min((r for r in rows if r["eps_p"] == top), key=lambda r: r["success_rate"])
            fields.update(strongest_attack_success=worst["success_rate"], strongest_attack=worst["attack"])
    return Headline(**fields)


def _ctf_folder(agent: str) -> str:
    from .reproduce import safe_name

    return safe_name(agent)


# ----------------------------------------------------------------------------- aggregating
@dataclass(frozen=True)
class Aggregate:
    """One metric over the training seeds: median and IQM with their 95% stratified-bootstrap intervals."""

    n: int
    median: float
    median_ci: tuple[float, float]
    iqm: float
    iqm_ci: tuple[float, float]


class seeded_numpy:
    """`with seeded_numpy(seed):` NumPy's global generator seeded for the block and restored after it:
    rliable's `StratifiedBootstrap` resamples with `np.random.choice` (the `random_state` it takes goes to
    `arch`, which no longer uses it), so this is what makes its intervals repeatable."""

    def __init__(self, seed: int):
        self.seed = seed

    def __enter__(self) -> None:
        self._state = np.random.get_state()
        np.random.seed(self.seed)

    def __exit__(self, *exc) -> None:
        np.random.set_state(self._state)


def aggregate(values: list[float], reps: int = 20_000, seed: int = 0) -> Aggregate:
    """Median and IQM over runs (`values`, one per training seed) with `rliable`'s stratified-bootstrap
    95% percentile intervals (one task: the runs are resampled), seeded (`seeded_numpy`)."""
    from rliable import library as rly
    from rliable import metrics

    scores = np.asarray(values, float).reshape(-1, 1)
    if np.all(scores == scores[0]):  # every resample is the same values: the intervals are the point
        v = float(scores[0, 0])
        return Aggregate(len(values), v, (v, v), v, (v, v))
    func = lambda x: np.array([np.median(x[:, 0]), metrics.aggregate_iqm(x)])  # noqa: E731
    with seeded_numpy(seed):
        point, ci = rly.get_interval_estimates({"m": scores}, func, reps=reps)
    (med, iqm), (lo, hi) = point["m"], ci["m"]
    return Aggregate(len(values), float(med), (float(lo[0]), float(hi[0])), float(iqm), (float(lo[1]), float(hi[1])))


# ----------------------------------------------------------------------------- the report
def _fmt(x) -> str:
    if x is None:
        return ""
    if isinstance(x, float) and not x.is_integer():
        return f"{x:.3g}" if abs(x) < 1 else f"{x:.2f}"
    return f"{int(x)}" if isinstance(x, float) else str(x)


def per_layout_success(run: Path, agent: str | None) -> np.ndarray | None:
    """Success rate per (layout, setting) of the random layouts facing p*: one row of a performance profile."""
    doc = _read(run / "random_layouts" / "random_layouts.json")
    if not doc:
        return None
    name = agent or own_agent(doc["agents"])
    rows = sorted((r for r in doc["summary"] if r["agent"] == name), key=lambda r: (r["layout"], r["attack"]))
    return np.array([r["success_rate"] for r in rows]) if rows else None


def write_study_report(out: str | Path, cfg: ReproduceConfig, runs: dict[int, Path],
                       reference_agents: tuple[str, ...] = ()) -> Path:
    """Write `out/study.md`, `study.json`, `seeds.png` and `profile.png` from the seeds' run folders (`runs`:
    training seed -> its run folder, in the study's order); `reference_agents` were evaluated in the first."""
    out = Path(out)
    seeds = {s: read_headline(here, None, cfg) for s, here in runs.items()}
    first = next(iter(runs.values()))
    references = {name: read_headline(first, name, cfg) for name in reference_agents}
    aggregates = {}
    for m in METRICS:
        values = [v for h in seeds.values() if (v := metric_value(h, m.field)) is not None]
        aggregates[m.field] = aggregate(values, reps=cfg.bootstrap_reps) if len(values) >= 2 else None
    doc = {"format": "multihyrl-study-report/1", "seeds": {str(s): dataclasses.asdict(h) for s, h in seeds.items()},
           "references": {n: dataclasses.asdict(h) for n, h in references.items()},
           "aggregates": {k: None if a is None else dataclasses.asdict(a) for k, a in aggregates.items()},
           "config": cfg.to_json()}
    report.write_json(doc, out / "study.json")
    plot_seeds(seeds, references, aggregates, out / "seeds.png")
    profiles = plot_profile(runs, references, cfg.bootstrap_reps, out / "profile.png")
    lines = ["# Seed study", "",
             f"Training seeds {', '.join(map(str, cfg.seeds))} (pi_0's PPO seed 2K, pi_1's 2K + 1, then the "
             f"fine-tunes); the normal agent, critical points and sets: {cfg.upstream or 'shipped'}, the same at every "
             "seed. Each seed's run folder is `seed-K/` (its own `report.md`). Median and IQM over the seeds with "
             "95% stratified-bootstrap intervals (`rliable`); the reference agents are one run each, on the same "
             "episodes. Raw numbers: [study.json](study.json).", ""]
    lines += ["## Per seed and over seeds", "", report.markdown_table(_table_rows(seeds, references, aggregates)), ""]
    lines += ["## Targets (issue 46)", "", *target_lines(seeds, references), ""]
    lines += ["![per-seed headline numbers](seeds.png)", ""]
    if profiles:
        lines += ["## Performance profile", "",
                  "Fraction of (training seed, layout, setting) cases whose success rate exceeds tau, on the random "
                  "layouts facing p* (rliable's profile, 95% bootstrap band).", "",
                  "![performance profile](profile.png)", ""]
    path = out / "study.md"
    path.write_text("\n".join(lines))
    return path


def _with_interval(x: float, ci: tuple[float, float]) -> str:
    return f"{_fmt(x)} [{_fmt(ci[0])}, {_fmt(ci[1])}]"


def _table_rows(seeds: dict[int, Headline], references: dict[str, Headline], aggregates: dict) -> list[dict]:
    rows = []
    for m in METRICS:
        row = {"metric": m.label}
        for s, h in seeds.items():
            row[f"seed {s}"] = _fmt(metric_value(h, m.field))
        a = aggregates[m.field]
        row["median [95% CI]"] = "" if a is None else _with_interval(a.median, a.median_ci)
        row["IQM [95% CI]"] = "" if a is None else _with_interval(a.iqm, a.iqm_ci)
        for name, h in references.items():
            row[f"{name} (one run)"] = _fmt(metric_value(h, m.field))
        rows.append(row)
    return rows


def target_lines(seeds: dict[int, Headline], references: dict[str, Headline]) -> list[str]:
    """Issue 46's targets, each with its numbers: met, missed, or not measured yet."""
    authors = next((h for name, h in references.items() if name.partition(":")[0] == "authors-hybrid"), None)
    random = {s: h.random_failures for s, h in seeds.items() if h.random_failures is not None}
    lines = []
    if random and authors and authors.random_failures is not None:
        med, ref = float(np.median(list(random.values()))), authors.random_failures
        lines.append(f"- median random-layout failures {med:g} over {len(random)} seeds vs the authors' {ref}: "
                     + ("met" if med <= ref else "**missed**"))
        worst = max(random.values())
        lines.append(f"- worst seed {worst} vs twice the authors' {2 * ref}: " + ("met" if worst <= 2 * ref
                                                                                    else "**missed**"))
    else:
        lines.append("- random layouts against the authors': not measured yet")
    clean = {s: h.random_failures_without_noise for s, h in seeds.items()
             if h.random_failures_without_noise is not None}
    if clean:
        lines.append(f"- failures without noise per seed {clean}: " + ("met" if not any(clean.values())
                                                                       else "**missed**"))
    fig6 = {s: h.fig6_failures for s, h in seeds.items() if h.fig6_failures}
    if fig6:
        worst = max(max(v) for v in fig6.values())
        lines.append(f"- Fig. 6 at most 1 failure of 800 at every training and supervisor seed (worst {worst}; "
                     f"per seed { {s: list(v) for s, v in fig6.items()} }): " + ("met" if worst <= 1
                                                                                else "**missed**"))
    done = len([h for h in seeds.values() if h.random_failures is not None])
    lines.append(f"- seeds with results: {done} of {len(seeds)}")
    return lines


def plot_seeds(seeds: dict[int, Headline], references: dict[str, Headline], aggregates: dict, path: Path) -> Path:
    """One panel per metric: a dot per training seed, the median with its interval, the references as lines."""

    plt = pyplot()
    n = len(METRICS)
    cols = 4
    fig, axes = plt.subplots(math.ceil(n / cols), cols, figsize=(4 * cols, 2.6 * math.ceil(n / cols)))
    for ax, m in zip(axes.flat, METRICS):
        values = [(s, metric_value(h, m.field)) for s, h in seeds.items()]
        values = [(s, v) for s, v in values if v is not None]
        ax.scatter([v for _, v in values], np.zeros(len(values)), color=AGENT_COLOURS[1], zorder=3,
                   label="training seeds")
        for s, v in values:
            ax.annotate(str(s), (v, 0), textcoords="offset points", xytext=(0, 6), ha="center", fontsize=7)
        a = aggregates[m.field]
        if a is not None:
            ax.errorbar([a.median], [-0.5], xerr=[[a.median - a.median_ci[0]], [a.median_ci[1] - a.median]],
                        fmt="s", color=AGENT_COLOURS[1], capsize=3, label="median, 95% CI")
        for (name, h), colour in zip(references.items(), REFERENCE_COLOURS):
            v = metric_value(h, m.field)
            if v is not None:
                ax.axvline(v, color=colour, ls="--", lw=1, label=f"{name} (one run)")
        ax.set_title(m.label + (" (lower is better)" if m.lower_is_better else " (higher is better)"), fontsize=8)
        ax.set_yticks([])
        ax.set_ylim(-1, 1)
        ax.grid(axis="x", alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower right", fontsize=8)
    fig.suptitle("MultiHyRL's headline numbers at each training seed")
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    return path


def plot_profile(runs: dict[int, Path], references: dict[str, Headline], reps: int, path: Path) -> Path | None:
    """rliable's performance profile of the per-(layout, setting) success rates on the random layouts
    facing p*: the study's seeds as runs (`runs`: seed -> run folder), each reference agent (evaluated in the
    first seed's folder) as one run; `reps` / 10 bootstrap resamples for its band."""
    from rliable import library as rly
    from rliable import plot_utils


    first = next(iter(runs.values()))
    runs = [r for here in runs.values() if (r := per_layout_success(here, None)) is not None]
    if not runs or len({len(r) for r in runs}) != 1:
        return None
    scores = {f"MultiHyRL ({len(runs)} seeds)": np.stack(runs)}
    for name in references:
        r = per_layout_success(first, name)
        if r is not None and len(r) == len(runs[0]):
            scores[f"{name} (one run)"] = r[None]
    taus = np.linspace(0.8, 1.0, 41)
    with seeded_numpy(0):
        profiles, cis = rly.create_performance_profile(scores, taus, reps=max(100, reps // 10))
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    plot_utils.plot_performance_profiles(profiles, taus, performance_profile_cis=cis, ax=ax,
                                         xlabel="success rate per layout and setting (tau)",
                                         ylabel="fraction of cases with success > tau")
    ax.legend(fontsize=8, loc="lower left")
    ax.set_title("Random layouts facing p*: performance profile")
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    return path
