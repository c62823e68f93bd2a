"""`multihyrl experiment robustness`: every agent against every attack over a range of budgets.

Attacks (`sim.noise`, `sim.attacks`): `square` (eq. 15), `uniform` (i.i.d. in the box), `bias`
(the worst of the box's constant offsets, per start), `action`, `lookahead` and `switch` (search
attacks, white box), `learned:NAME` (a trained adversary, `multihyrl.adversary`, run at its own
budget only), and `worst`: per start, a success only if it succeeds under every attack run.
Budgets sweep eps_p at eps_xi = 0 and eps_xi at eps_p = 0. Each (agent, layout, attack) is one
batched simulation over all budgets (and for `bias`, all offsets), the three fixed signals (`square`,
`uniform`, `bias`) share one, and the zero budget, where no attack perturbs anything, is simulated
once per (agent, layout) for every attack (`run_every_attack`).

Agents by default: the normal agent, the noise-trained PPO baseline, MultiHyRL under the paper's
focus rule and under the band rule (`hybrid:band=0.57`, eps*_lambda = 0.10, docs/METHOD.md §8.1),
the authors' MultiHyRL, and the ablation without hysteresis. Starts: each start set as given (facing p*) and
turned by pi (p* behind the vehicle, where heading noise near e_theta = +-pi can flip the turn), the latter over
`AWAY_HORIZON_S`; `worst` is taken per start, so per facing.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import layouts, report
from .config import EVAL, EnvConfig, samples_of
from .env.dynamics import wrap_angle
from .errors import MultiHyRLError
from .figures import agent_colours, pyplot, save_figure
from .sim import ConstantBias, SimConfig, SquareWave, UniformNoise, as_signal, evaluate
from .sim.attacks import box_offsets, search_attack
from .sim.ics import for_layout
from .types import EpisodeOutcome

ATTACKS = ("square", "uniform", "bias", "action", "lookahead", "switch", "learned:adversary-normal",
           "learned:adversary-hybrid")
"""The attacks run by default; `worst` is derived from those run."""
KINDS = ("square", "uniform", "bias", "action", "lookahead", "switch")
"""The attack kinds swept over every budget (`learned:NAME` is run at its adversary's budget)."""
BAND = 0.57
"""The band rule's beta in the default agents (eps*_lambda >= beta / (4 sqrt 2) = 0.10): the largest of the
candidates 0.3, 0.57 and 0.85 with no failure on the `validation` layouts, measured with one training run of
the default pair (docs/METHOD.md §8.1)."""

SEVERITY = (EpisodeOutcome.COLLISION, EpisodeOutcome.OUT_OF_BOUNDS, EpisodeOutcome.STUCK, EpisodeOutcome.SETTLED,
            EpisodeOutcome.REACHED)
"""Per start, the outcome that counts when several attacks (or offsets) are combined: the first of these."""


FACINGS = ("towards", "away")
"""The starts' headings of the grid: as the start set gives them (facing p*), and turned by pi (p* behind)."""
AWAY_HORIZON_S = 20.0
"""Seconds an episode from a start facing away lasts (turning round takes time: `reproduce`'s
`away_horizon_s`); the other starts keep the environment's horizon (the paper's 10 s)."""


@dataclass(frozen=True)
class RobustnessConfig:
    agents: tuple[str, ...] = ("normal", "normal-noise", "hybrid", f"hybrid:band={BAND:g}", "authors-hybrid",
                               "hybrid:hysteresis=off")
    attacks: tuple[str, ...] = ATTACKS
    eps_p: tuple[float, ...] = (0.0, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4)  # at eps_xi = 0
    eps_xi: tuple[float, ...] = (0.1, 0.2, 0.3, 0.5)  # at eps_p = 0
    layouts: tuple[str, ...] = ("paper-8", "paper-10", "holdout")
    ics: str = "paper"
    facing: tuple[str, ...] = FACINGS  # every start as given, and turned away from p* (`turned_away`)
    seed: int = 0
    budgets_override: tuple[tuple[float, float], ...] = field(default=())
    env: EnvConfig = EVAL  # the simulation's environment (`SimConfig.env`)

    def __post_init__(self):
        if not self.facing or any(f not in FACINGS for f in self.facing) or len(set(self.facing)) < len(self.facing):
            raise MultiHyRLError(f"--facing: some of {', '.join(FACINGS)}, each once, got {list(self.facing)}")

    def env_of(self, facing: str) -> EnvConfig:
        """The environment of the starts `facing`: `AWAY_HORIZON_S` for those facing away."""
        return self.env.replace(horizon=samples_of(AWAY_HORIZON_S, self.env.dt)) if facing == "away" else self.env

    @property
    def budgets(self) -> list[tuple[float, float]]:
        if self.budgets_override:
            return [tuple(b) for b in self.budgets_override]
        return [(float(e), 0.0) for e in self.eps_p] + [(0.0, float(x)) for x in self.eps_xi if x > 0]


QUICK = RobustnessConfig(layouts=("paper-8",), ics="circle:7:20", facing=("towards",),
                         budgets_override=((0.0, 0.0), (0.1, 0.0), (0.2, 0.0)))
"""`--quick`: one layout, three budgets, 20 starts facing p*."""


def turned_away(starts: np.ndarray) -> np.ndarray:
    """The starts with their headings turned by pi (a start facing p* then has p* behind it)."""
    out = np.array(starts, np.float32)
    out[:, 2] = np.asarray(wrap_angle(out[:, 2] + np.float32(np.pi)))
    return out


def worst_outcome(outcomes: np.ndarray, axis: int) -> np.ndarray:
    """Along `axis`, the most severe outcome (`SEVERITY` order)."""
    rank = np.zeros_like(outcomes)
    for r, o in enumerate(SEVERITY):
        rank = np.where(outcomes == o, len(SEVERITY) - r, rank)
    best = np.argmax(rank, axis=axis)
    return np.take_along_axis(outcomes, np.expand_dims(best, axis), axis).squeeze(axis)


def _per_setting(ev) -> dict[str, np.ndarray]:
    """Outcomes and statistics of an evaluation as (settings, starts) arrays."""
    shape = (len(ev.attacks), ev.n_starts)
    out = {"outcome": ev.raw.outcome.reshape(shape), "min_clearance": ev.raw.min_clearance.reshape(shape)}
    for k in ("q_switches", "lambda_switches"):
        if k in ev.raw.stats:
            out[k] = ev.raw.stats[k].reshape(shape)
    return out


def _worst_per_budget(arrays: dict[str, np.ndarray], n_budgets: int, width: int) -> dict[str, np.ndarray]:
    """(budgets x width settings, starts) arrays to (budgets, starts): per start the worst of the
    budget's `width` settings (the most severe outcome, the smallest clearance, the most switches)."""
    block = {k: v.reshape(n_budgets, width, -1) for k, v in arrays.items()}
    if width == 1:
        return {k: v[:, 0] for k, v in block.items()}
    return {k: worst_outcome(v, axis=1) if k == "outcome" else v.min(axis=1) if k == "min_clearance" else v.max(axis=1)
            for k, v in block.items()}


def check_attack(kind: str) -> None:
    """Refuse an attack name that is neither a kind nor `learned:NAME_OR_DIR` of an existing adversary."""
    if kind.startswith("learned:"):
        from .adversary import adversary_path

        adversary_path(kind.partition(":")[2])
    elif kind not in KINDS:
        raise MultiHyRLError(f"--attack {kind}: expected some of {', '.join(KINDS)} or learned:NAME_OR_DIR")


def learned_budget(kind: str) -> tuple[float, float]:
    from .adversary import load_adversary

    cfg = load_adversary(kind.partition(":")[2])[1]
    return float(cfg.eps_p), float(cfg.eps_xi)


SIGNALS = ("square", "uniform", "bias")
"""The attack kinds that are fixed signals (no victim in the loop): `run_signals` runs them in one simulation."""

NOISELESS = (0.0, 0.0)


def signal_settings(kind: str, budgets: list) -> tuple[list, int]:
    """The settings of a fixed-signal kind at every budget, and how many per budget: one, or for
    `bias` the box's offsets (`box_offsets`, padded by repeats to the widest budget's count)."""
    if kind == "bias":
        offsets = [box_offsets(ep, exi) or [(0.0, 0.0, 0.0)] for ep, exi in budgets]
        width = max(len(o) for o in offsets)
        return [ConstantBias(*o[i % len(o)]) for o in offsets for i in range(width)], width
    return [(SquareWave if kind == "square" else UniformNoise)(ep, exi) for ep, exi in budgets], 1


def run_signals(controller, agent: str, layout, requests: dict[str, tuple[str, list]], starts, seed: int,
                sim: SimConfig = SimConfig()) -> dict[str, dict[str, np.ndarray]]:
    """Fixed-signal kinds in one batched simulation: `requests` maps a name to (kind, budgets); per
    name, arrays (budgets, starts). `sim.noise.as_signal` makes every setting one type, each
    perturbing exactly as its own kind, and the episode keys depend on the start only, so sharing
    the batch changes no draw."""
    plans = {name: (kind_budgets[1], *signal_settings(*kind_budgets)) for name, kind_budgets in requests.items()}
    settings = [as_signal(a) for _, kind_settings, _ in plans.values() for a in kind_settings]
    flat = _per_setting(evaluate(controller, layout, settings, starts, seed=seed, agent=agent, cfg=sim))
    out, first = {}, 0
    for name, (budgets, kind_settings, width) in plans.items():
        rows = slice(first, first + len(kind_settings))
        out[name] = _worst_per_budget({k: v[rows] for k, v in flat.items()}, len(budgets), width)
        first += len(kind_settings)
    return out


def run_attack(controller, agent: str, layout, kind: str, budgets, starts, seed: int,
               sim: SimConfig = SimConfig()) -> dict[str, np.ndarray]:
    """One batched simulation of an agent under one attack kind at every budget: arrays (budgets, starts).
    A learned adversary runs at its own budget; elsewhere its outcomes read `reached` (it takes no
    part in `worst` there) and no row is written for them."""
    schedule = layout.schedule()
    if kind.startswith("learned:"):
        from .adversary import learned_attack

        attack = learned_attack(kind.partition(":")[2], layout, schedule)
        ev = evaluate(controller, layout, [attack], starts, seed=seed, agent=agent, cfg=sim)
        one = {k: v[0] for k, v in _per_setting(ev).items()}
        own = [j for j, b in enumerate(budgets) if b == (float(attack.eps_p), float(attack.eps_xi))]
        out = {k: np.stack([v if j in own else np.full_like(v, EpisodeOutcome.REACHED if k == "outcome" else
                                                             (np.inf if k == "min_clearance" else 0))
                            for j in range(len(budgets))]) for k, v in one.items()}
        out["run"] = np.array([j in own for j in range(len(budgets))])
        return out
    if kind in SIGNALS:
        settings, width = signal_settings(kind, budgets)
    else:
        settings, width = [search_attack(kind, ep, exi, layout, schedule) for ep, exi in budgets], 1
    ev = evaluate(controller, layout, settings, starts, seed=seed, agent=agent, cfg=sim)
    return _worst_per_budget(_per_setting(ev), len(budgets), width)


def with_noiseless(attacked: dict[str, np.ndarray], noiseless: dict[str, np.ndarray], budgets) -> dict[str, np.ndarray]:
    """Arrays (budgets, starts) of one attack from its run at the nonzero budgets (`attacked`, in
    `budgets`' order) and the unattacked run (`noiseless`, one row) for the zero budget: an attack
    with a zero budget perturbs nothing, so its outcomes are the unattacked ones (`tests/test_attacks.py`)."""
    row = {b: i for i, b in enumerate(b for b in budgets if b != NOISELESS)}
    return {k: np.stack([v[0] if b == NOISELESS else attacked[k][row[b]] for b in budgets])
            for k, v in noiseless.items() if not row or k in attacked}


def run_every_attack(controller, agent: str, layout, kinds, budgets, starts, seed: int,
                     sim: SimConfig = SimConfig()) -> dict[str, dict[str, np.ndarray]]:
    """Per attack kind, arrays (budgets, starts), with every simulation shared that can be: the zero
    budget once for all kinds (`with_noiseless`) and the fixed signals together (`run_signals`).
    Each kind's perturbations are those of its own `run_attack`; the batch's shape changes XLA's
    summation order, and the closed loop can amplify that rounding into a slightly different path
    (in `--quick`: every outcome the same, one mean clearance 2e-4 apart)."""
    attacked = [b for b in budgets if b != NOISELESS]
    requests = {kind: (kind, attacked) for kind in kinds if kind in SIGNALS and attacked}
    if len(attacked) < len(budgets):
        requests["noiseless"] = ("square", [NOISELESS])
    shared = run_signals(controller, agent, layout, requests, starts, seed, sim) if requests else {}
    noiseless = shared.get("noiseless")
    out = {}
    for kind in kinds:
        if kind.startswith("learned:"):  # its own budget only
            out[kind] = run_attack(controller, agent, layout, kind, budgets, starts, seed, sim)
            continue
        if kind in SIGNALS:
            part = shared.get(kind, {})
        else:
            part = run_attack(controller, agent, layout, kind, attacked, starts, seed, sim) if attacked else {}
        out[kind] = part if noiseless is None else with_noiseless(part, noiseless, budgets)
    return out


def _row(agent, kind, budget, layout_name, facing, arrays, j) -> dict:
    outcomes = arrays["outcome"][j]
    counts = report.outcome_counts(outcomes)
    n = len(outcomes)
    k = report.successes(counts)
    low, high = report.wilson_interval(k, n)
    row = {"agent": agent, "attack": kind, "eps_p": budget[0], "eps_xi": budget[1], "layout": layout_name,
           "facing": facing,
           "episodes": n, "success": k, "success_rate": round(k / n, 4), "ci95": [round(low, 4), round(high, 4)],
           "collision": counts["collision"], "stuck": counts["stuck"], "out_of_bounds": counts["out_of_bounds"],
           "mean_min_clearance": round(float(np.mean(arrays["min_clearance"][j])), 4)}
    for key in ("q_switches", "lambda_switches"):
        if key in arrays:
            row[f"mean_{key}"] = round(float(np.mean(arrays[key][j])), 2)
            row[f"max_{key}"] = int(np.max(arrays[key][j]))
    return row


def run(out: str | Path, cfg: RobustnessConfig = RobustnessConfig(), progress: bool = True) -> dict:
    """Every agent x layout x attack x budget; JSON, Markdown and the figure under `out`."""
    import jax
    from tqdm import tqdm

    from .agents import expand_layouts, make_controller, portable_layout_name

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for kind in cfg.attacks:
        check_attack(kind)
    # a learned adversary's budget joins the sweep (one more budget if it is not on the grid)
    budgets = list(dict.fromkeys(cfg.budgets + [learned_budget(k) for k in cfg.attacks if k.startswith("learned:")]))
    names = expand_layouts(list(cfg.layouts))
    rows = []
    t0 = time.perf_counter()
    # layouts outer: agents of one layout share compiles; then the starts' facing (one horizon each)
    cases = [(a, n, f) for n in names for f in cfg.facing for a in cfg.agents]
    n_obstacles = {n: layouts.load(n).n_obstacles for n in names}
    bar = tqdm(total=len(cases), desc="robustness", unit="agent x layout x facing", disable=not progress)
    for i, (agent, name, facing) in enumerate(cases):
        controller = make_controller(agent)
        layout = layouts.load(name)
        label = Path(name).stem if name.endswith(".json") else name
        starts = for_layout(cfg.ics, layout)
        starts = turned_away(starts) if facing == "away" else starts
        bar.set_postfix_str(f"{agent} / {label} / facing {facing}")
        per_attack = run_every_attack(controller, agent, layout, cfg.attacks, budgets, starts, cfg.seed,
                                      SimConfig(env=cfg.env_of(facing)))
        bar.update()
        stacked = {"outcome": worst_outcome(np.stack([v["outcome"] for v in per_attack.values()]), axis=0),
                   "min_clearance": np.min([v["min_clearance"] for v in per_attack.values()], axis=0)}
        for kind, arrays in [*per_attack.items(), ("worst", stacked)]:
            rows += [_row(agent, kind, b, label, facing, arrays, j) for j, b in enumerate(budgets)
                     if arrays.get("run", np.ones(len(budgets), bool))[j]]
        # each executable keeps memory mappings, and a long grid would reach the kernel's limit on
        # them (vm.max_map_count): drop them when the obstacle count (hence every shape) changes
        if i + 1 == len(cases) or n_obstacles[cases[i + 1][1]] != n_obstacles[name]:
            jax.clear_caches()
    bar.close()
    seconds = time.perf_counter() - t0
    summary = pooled(rows)
    certified = certify(names, bands=sorted({band_of(a) for a in cfg.agents if band_of(a) > 0}))
    doc = {"experiment": "robustness", "config": {**cfg.__dict__, "env": asdict(cfg.env), "budgets": budgets,
                                                  "layout_files": [portable_layout_name(n) for n in names]},
           "seconds": seconds, "certified": certified, "summary": summary, "rows": rows}
    report.write_json(doc, out / "robustness.json")
    (out / "robustness.md").write_text(report.markdown_table(_table(summary)) + "\n")
    figure = plot(summary, out / "robustness.png", certified)
    return {"figure": str(figure), "table": str(out / "robustness.md"), "json": str(out / "robustness.json"),
            "csv": str(report.write_csv(_table(summary), out / "robustness.csv")), "seconds": seconds,
            "episodes": int(sum(r["episodes"] for r in rows if r["attack"] in cfg.attacks)), "rows": summary}


def band_of(agent: str) -> float:
    """The band rule's beta of a MultiHyRL agent spec (`hybrid:...,band=B`, any of
    `agents.HYBRID_FAMILIES`), 0 for any other agent."""
    from .agents import HYBRID_FAMILIES

    for item in agent.partition(":")[2].split(",") if agent.partition(":")[0] in HYBRID_FAMILIES else ():
        key, _, value = item.partition("=")
        if key == "band":
            return float(value)
    return 0.0


def certify(names: list[str], bands: list[float] = ()) -> dict[str, dict]:
    """`hybrid.sets.certified_budgets` of the shipped sets on each layout, under the paper's focus
    rule and under each band rule in `bands` (`eps_star_lambda_band_B`)."""
    from .hybrid.sets import certified_budgets, load

    sets = load()
    out = {}
    for name in names:
        layout = layouts.load(name)
        c = certified_budgets(sets, layout)
        entry = {k: c[k] for k in ("eps_star_q", "eps_star_lambda", "gap_q", "gap_lambda", "narrowest_lambda_pair")}
        for band in bands:
            entry[f"eps_star_lambda_band_{band:g}"] = certified_budgets(sets.with_band(band), layout)["eps_star_lambda"]
        out[Path(name).stem if name.endswith(".json") else name] = entry
    return out


def pooled(rows: list[dict]) -> list[dict]:
    """Rows summed over layouts: per agent x attack x budget x facing."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["agent"], r["attack"], r["eps_p"], r["eps_xi"], r["facing"]), []).append(r)
    out = []
    for (agent, attack, ep, exi, facing), rs in groups.items():
        n, k = sum(r["episodes"] for r in rs), sum(r["success"] for r in rs)
        low, high = report.wilson_interval(k, n)
        out.append({"agent": agent, "attack": attack, "eps_p": ep, "eps_xi": exi, "facing": facing, "episodes": n,
                    "success": k,
                    "success_rate": round(k / n, 4), "ci95": [round(low, 4), round(high, 4)],
                    "collision": sum(r["collision"] for r in rs), "stuck": sum(r["stuck"] for r in rs),
                    "layouts": len(rs)})
    return out


def _table(summary: list[dict]) -> list[dict]:
    return [{"agent": s["agent"], "attack": s["attack"], "eps_p": s["eps_p"], "eps_xi": s["eps_xi"],
             "facing": s["facing"], "success": f"{s['success']} / {s['episodes']}", "rate": s["success_rate"],
             "95% CI": f"[{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}]", "collision": s["collision"], "stuck": s["stuck"]}
            for s in summary]


def plot(summary: list[dict], path: Path, certified: dict | None = None) -> Path:
    """Success against the budget: one panel per attack (columns), eps_p sweep (top) and eps_xi
    sweep (bottom), one line per agent (dashed: its starts facing away), 95% intervals as bands. A grid
    with one budget per sweep is drawn as dots instead (`plot_budget_points`)."""
    if (len({s["eps_p"] for s in summary if s["eps_xi"] == 0}) <= 1
            and len({s["eps_xi"] for s in summary if s["eps_p"] == 0}) <= 1):  # no sweep to draw a line along
        return plot_budget_points(summary, path)
    plt = pyplot()
    attacks = list(dict.fromkeys(s["attack"] for s in summary))
    agents = list(dict.fromkeys(s["agent"] for s in summary))
    facings = list(dict.fromkeys(s["facing"] for s in summary))
    colours = agent_colours(agents)
    sweeps = [(k, o) for k, o in (("eps_p", "eps_xi"), ("eps_xi", "eps_p"))
              if any(s[o] == 0.0 and s[k] > 0 for s in summary)] or [("eps_p", "eps_xi")]  # rows with data only
    fig, axes = plt.subplots(len(sweeps), len(attacks), figsize=(3.1 * len(attacks), 3.0 * len(sweeps) + 0.6),
                             squeeze=False, sharey=True)
    for c, attack in enumerate(attacks):
        for r, (axis_key, other) in enumerate(sweeps):
            ax = axes[r][c]
            for (a, agent), facing in ((a, f) for a in enumerate(agents) for f in facings):
                pts = sorted((s[axis_key], s["success_rate"], *s["ci95"]) for s in summary
                             if s["agent"] == agent and s["attack"] == attack and s[other] == 0.0
                             and s["facing"] == facing)
                if not pts:
                    continue
                x, y, lo, hi = map(np.array, zip(*pts))
                color, style = colours[a], "--" if facing == "away" else "-"
                label = f"{agent} (facing away)" if facing == "away" and len(facings) > 1 else agent
                if len(pts) == 1:  # one budget (a learned adversary's): points side by side with intervals
                    x = x + 0.006 * (a - (len(agents) - 1) / 2) + (0.003 if facing == "away" else 0.0)
                    ax.errorbar(x, y, yerr=[y - lo, hi - y], fmt="o" if facing != "away" else "s", ms=4, color=color,
                                capsize=3, label=label)
                    continue
                ax.plot(x, y, marker="o", ms=3, lw=1.2, ls=style, color=color, label=label)
                ax.fill_between(x, lo, hi, color=color, alpha=0.15 if facing != "away" else 0.08)
            if certified and axis_key == "eps_p":  # eps*_q (dotted) and the band rule's eps*_lambda (dashed)
                for entry in certified.values():
                    ax.axvline(entry["eps_star_q"], color="k", ls=":", lw=0.8)
                    for key in (k for k in entry if k.startswith("eps_star_lambda_band_")):
                        ax.axvline(entry[key], color="0.4", ls="--", lw=0.8)
            ax.set(ylim=(-0.02, 1.02), xlabel=f"{axis_key} ({other} = 0)")
            ax.grid(alpha=0.3)
            if r == 0:
                ax.set_title(attack, fontsize=9)
            if c == 0:
                ax.set_ylabel("success rate")
    seen = {}
    for ax in axes.ravel():  # one legend entry per agent, from whichever panel drew it
        for handle, label in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(label, handle)
    if seen:
        fig.legend(list(seen.values()), list(seen), loc="lower center", ncol=min(len(seen), 6), fontsize=8,
                   frameon=False)
    fig.suptitle("Success under attacks on the observation (95% Wilson bands); worst = every attack at once; "
                 "dotted: eps*_q, dashed: eps*_lambda of the band rule", fontsize=10)
    fig.tight_layout(rect=(0, 0.1 if len(sweeps) == 1 else 0.07, 1, 0.92 if len(sweeps) == 1 else 0.96))
    return save_figure(fig, path, tight=False)


def plot_budget_points(summary: list[dict], path: Path) -> Path:
    """A grid of one or two budgets: per budget (rows) and attack (columns), each agent's success as a dot with
    its 95% Wilson interval, agents side by side (circles: starts facing p*, squares: facing away)."""
    plt = pyplot()
    attacks = list(dict.fromkeys(s["attack"] for s in summary))
    agents = list(dict.fromkeys(s["agent"] for s in summary))
    facings = list(dict.fromkeys(s["facing"] for s in summary))
    budgets = sorted({(s["eps_p"], s["eps_xi"]) for s in summary}, reverse=True)
    colours = agent_colours(agents)
    fig, axes = plt.subplots(len(budgets), len(attacks), figsize=(2.2 * len(attacks) + 0.8, 2.6 * len(budgets) + 0.8),
                             squeeze=False, sharey=True)
    for r, (ep, exi) in enumerate(budgets):
        for c, attack in enumerate(attacks):
            ax = axes[r][c]
            for a, agent in enumerate(agents):
                for f, facing in enumerate(facings):
                    row = next((s for s in summary if s["agent"] == agent and s["attack"] == attack
                                and (s["eps_p"], s["eps_xi"]) == (ep, exi) and s["facing"] == facing), None)
                    if row is None:
                        continue
                    x = a + (f - (len(facings) - 1) / 2) * 0.3
                    y, (lo, hi) = row["success_rate"], row["ci95"]
                    ax.errorbar([x], [y], yerr=[[y - lo], [hi - y]], fmt="o" if facing == "towards" else "s", ms=5,
                                color=colours[a], capsize=3,
                                label=f"{agent}" + (" (facing away)" if facing == "away" and len(facings) > 1 else ""))
            if not ax.has_data():
                ax.set_axis_off()
                continue
            ax.set(ylim=(-0.02, 1.02), xlim=(-0.6, len(agents) - 0.4), xticks=[])
            ax.grid(axis="y", alpha=0.3)
            ax.set_title(f"{attack}\neps_p = {ep:g}, eps_xi = {exi:g}", fontsize=8)
            if c == 0:
                ax.set_ylabel("success rate")
    seen = {}
    for ax in axes.ravel():
        for handle, label in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(label, handle)
    fig.legend(list(seen.values()), list(seen), loc="lower center", ncol=min(len(seen), 6), fontsize=8, frameon=False)
    fig.suptitle("Success under attacks on the observation, 95% Wilson intervals; worst = every attack per start",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0.12, 1, 0.93))
    return save_figure(fig, path, tight=False)
