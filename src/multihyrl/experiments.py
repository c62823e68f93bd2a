"""The experiments of `multihyrl experiment NAME`: the paper's Figs. 3 and 6, App. C.1 (fig8, in
`moving`) and C.2 (fig9), fresh random layouts (random_layouts) and the attack grid (robustness,
in `robustness`); capture the flag (App. C.3) is `ctf`.

Each writes, under its output folder, a Markdown and a CSV table of every outcome class per
setting, a JSON with the full per-episode records, the agents, the seed and the command's
settings, and (all but random_layouts) the figure (PNG).
"""

from __future__ import annotations

import time
from pathlib import Path

from . import layouts, report
from .agents import expand_layouts, make_controller, parse_attack
from .artifacts import ROOT, agent_path, load_policy
from .config import EVAL, EnvConfig
from .errors import MultiHyRLError
from .plots import plot_evaluations
from .sim import PAPER_NOISE, Evaluation, SimConfig, SquareWave, evaluate
from .sim.evaluate import switch_counts
from .sim.ics import for_layout


def summary_rows(evaluations: list[Evaluation]) -> list[dict]:
    """One row per (agent, layout, setting): outcome counts, success rate and means."""
    rows = []
    for ev in evaluations:
        for i, attack in enumerate(ev.attacks):
            c = ev.counts(i)
            arr = ev.setting(i)
            row = {"agent": ev.agent, "layout": ev.layout.name, "attack": attack.label,
                   "eps_p": round(float(attack.eps_p), 6), "eps_xi": round(float(attack.eps_xi), 6), **c,
                   "success_rate": report.success_rate(c),
                   "mean_time": round(float(arr.time.mean()), 3),
                   "mean_final_distance": round(float(arr.final_distance.mean()), 4),
                   "mean_u_r_sign_changes": round(float(arr.u_r_sign_changes.mean()), 2)}
            for k in switch_counts(arr):
                row[f"mean_{k}"] = round(float(arr.stats[k].mean()), 2)
            rows.append(row)
    return rows


def run_grid(agents: list[str], layout_names: list[str], noise, *, ics: str = "paper", seed: int = 0,
             out: str | Path, stem: str, record: bool = True, title: str | None = None,
             progress: bool = True, attacks: tuple[str, ...] = (), env: EnvConfig = EVAL) -> dict:
    """Every agent x layout x noise setting; figure, tables and JSON under `out`. `attacks`
    (`--attack KIND[:EPS_P,EPS_XI]` specs, `agents.parse_attack`) replace the square-wave
    settings `noise` when given; `env` is the simulation's environment (`SimConfig.env`). The
    progress bar counts (layout, agent) evaluations; the first of each compiles."""
    from tqdm import tqdm


    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = SimConfig(record_trajectory=record, env=env)
    specs = tuple(attacks)
    evaluations = []
    start = time.perf_counter()
    cases = [(name, agent) for name in layout_names for agent in agents]
    bar = tqdm(cases, desc=stem, unit="eval", disable=not progress)
    for layout_name, agent in bar:
        layout = layouts.load(layout_name)
        # one batched evaluation per attack type (settings of one type share a compiled simulation)
        groups = [parse_attack(spec, layout) for spec in specs] if specs else [[SquareWave(*e) for e in noise]]
        bar.set_postfix_str(f"{agent} on {layout_name}, {sum(map(len, groups))} settings")
        controller = make_controller(agent)
        evaluations += [evaluate(controller, layout, group, for_layout(ics, layout), seed=seed, agent=agent, cfg=cfg)
                        for group in groups]
    bar.close()
    seconds = time.perf_counter() - start
    rows = summary_rows(evaluations)
    csv_path, md_path = report.write_tables(rows, out, stem)
    fig = None if not record else plot_evaluations(evaluations, out / f"{stem}.png",
                           titles=[f"{ev.agent}, {ev.layout.name}" for ev in evaluations for _ in ev.attacks],
                           title=title)
    doc = {"experiment": stem, "agents": agents, "layouts": layout_names,
           **({"attacks": list(specs)} if specs else {"noise": [list(e) for e in noise]}), "ics": ics, "seed": seed,
           "horizon_s": round(cfg.n_samples * env.dt, 6), "seconds": seconds,
           "episodes": sum(ev.n_starts * len(ev.attacks) for ev in evaluations), "summary": rows,
           "results": [ev.to_json() for ev in evaluations]}
    report.write_json(doc, out / f"{stem}.json")
    return {"figure": str(fig) if fig else None, "table": str(md_path), "csv": str(csv_path),
            "json": str(out / f"{stem}.json"), "seconds": seconds, "episodes": doc["episodes"], "rows": rows}


def experiment(default_agents: tuple[str, ...]):
    """Register a figure as `multihyrl experiment NAME` with the agents it runs by default."""

    def register(fn):
        fn.default_agents = default_agents
        EXPERIMENTS[fn.__name__] = fn
        return fn

    return register


EXPERIMENTS: dict = {}
"""`multihyrl experiment` entries by name: fn(out, agents=..., seed=..., progress=...) -> result dict."""


@experiment(default_agents=("normal",))
def fig3(out: str | Path, agents: tuple[str, ...] = ("normal",), seed: int = 0, progress: bool = True,
         attacks: tuple[str, ...] = ()) -> dict:
    """Fig. 3: the normal agent on `paper-4` without noise and with position noise eps_p = 0.2
    (`attacks`: other attacks instead)."""
    return run_grid(list(agents), ["paper-4"], [(0.0, 0.0), (0.2, 0.0)], seed=seed, out=out, stem="fig3",
                    progress=progress, attacks=attacks,
                    title="Fig. 3: one policy on paper-4, without noise and under position noise (eq. 15)")


@experiment(default_agents=("normal", "hybrid"))
def fig6(out: str | Path, agents: tuple[str, ...] = ("normal", "hybrid"), seed: int = 0,
         progress: bool = True, attacks: tuple[str, ...] = ()) -> dict:
    """Fig. 6: the normal agent and MultiHyRL on `paper-8` and `paper-10` under the four noise
    settings of Sec. 5 (`attacks`: other attacks instead)."""
    return run_grid(list(agents), ["paper-8", "paper-10"], PAPER_NOISE, seed=seed, out=out, stem="fig6",
                    progress=progress, attacks=attacks,
                    title="Fig. 6: the paper's four noise settings (eq. 15) on paper-8 and paper-10, 100 starts each")


@experiment(default_agents=("normal", "hybrid"))
def fig9(out: str | Path, agents: tuple[str, ...] = ("normal", "hybrid"), seed: int = 0,
         progress: bool = True, attacks: tuple[str, ...] = ()) -> dict:
    """App. C.2 / Fig. 9: `radii-varied` (radii 0.4-0.9, sets built for 0.5) under the four noise
    settings of Sec. 5 from the paper's 100 starts (`attacks`: other attacks instead)."""
    return run_grid(list(agents), ["radii-varied"], PAPER_NOISE, seed=seed, out=out, stem="fig9",
                    progress=progress, attacks=attacks,
                    title="Fig. 9 (App. C.2): obstacles of radii 0.4-0.9, the paper's four noise settings")


@experiment(default_agents=("normal", "hybrid"))
def fig8(out: str | Path, agents: tuple[str, ...] = ("normal", "hybrid"), seed: int = 0, progress: bool = True,
         runs: int = 200) -> dict:
    """App. C.1 / Fig. 8: moving obstacles with a switching set point (`multihyrl.moving`)."""
    from . import moving

    return moving.fig8(out, agents, seed=seed, runs=runs, progress=progress)


@experiment(default_agents=("hybrid", "authors-hybrid"))
def random_layouts(out: str | Path, agents: tuple[str, ...] = ("hybrid", "authors-hybrid"), seed: int = 0,
                   progress: bool = True, n_layouts: int = 33, first_seed: int = 7001, obstacles=(6, 12),
                   within: float = 6.0, ics: str = "circle:7:40", env: EnvConfig = EVAL) -> dict:
    """Beyond the paper: `n_layouts` random (O1)-(O3) layouts with `obstacles` (min, max) obstacles
    (cycled), centres within `within` of p*, drawn from seeds `first_seed`, ... (a seed whose draw
    does not fit is skipped), under the paper's four noise settings from circle starts. The
    layouts are written under `out/layouts/`; no trajectories are kept."""
    from .errors import LayoutError

    out = Path(out)
    lo, hi = obstacles
    if not 1 <= lo <= hi:
        raise MultiHyRLError(f"obstacles must be 1 <= min <= max, got {obstacles}")
    paths, seed_ = [], first_seed - 1
    for i in range(n_layouts):
        while True:
            seed_ += 1
            try:
                layout = layouts.random_layout(seed_, lo + i % (hi - lo + 1), extent=within, within=within,
                                               max_tries=20_000)
                break
            except LayoutError:
                continue
        paths.append(str(report.write_json({**layout.to_dict(), "name": f"random-{seed_}"},
                                           out / "layouts" / f"random-{seed_}.json")))
    result = run_grid(list(agents), paths, PAPER_NOISE, ics=ics, seed=seed, out=out, stem="random_layouts",
                      record=False, progress=progress, env=env,
                      title=f"{n_layouts} random layouts, {lo}-{hi} obstacles, the paper's four noise settings")
    totals = {row.pop("agent"): row for row in report.failure_rows(result["rows"], keys=("agent",))}
    report.write_json(totals, out / "random_layouts_totals.json")
    return {**result, "totals": totals}


@experiment(default_agents=())
def robustness(out: str | Path, agents: tuple[str, ...] = (), seed: int = 0, progress: bool = True,
               **options) -> dict:
    """Beyond the paper: every agent against every attack over a range of budgets (`multihyrl.robustness`).
    `options`: RobustnessConfig fields (attacks, eps_p, eps_xi, layouts, ics) and `quick`."""
    from dataclasses import replace

    from . import robustness as R

    quick = options.pop("quick", False)
    cfg = replace(R.QUICK if quick else R.RobustnessConfig(), seed=seed, **options)
    if agents:
        cfg = replace(cfg, agents=tuple(agents))
    return R.run(out, cfg, progress=progress)


def select_hybrid(pi0s: list[str], pi1s: list[str], layout_names: list[str], noise=PAPER_NOISE, *,
                  ics: str = "circle:7:100", seed: int = 0, sets: str | None = None,
                  progress: bool = True, attacks: tuple[str, ...] = ()) -> list[dict]:
    """Model selection of (pi_0, pi_1) on *validation* layouts: every pair under the hybrid
    supervisor (Sec. 4.5), every layout x noise setting; rows sorted best first (fewest failures,
    then fewest collisions). Keep the layouts of the reported figure out of `layout_names`, or
    the figure's numbers are biased by the selection. `validation` and `holdout` name the shipped
    random layouts (artifacts/layouts/): choose on the first, report on the second. `attacks`
    (`--attack` specs) replace the square-wave settings `noise` when given.

    Policies are renamed to one fixed name so that each layout compiles once for all pairs."""
    from dataclasses import replace

    from tqdm import tqdm

    from .hybrid.sets import load
    from .hybrid.supervisor import HybridController
    from .learning.checkpoint import read_sidecar

    if not pi0s or not pi1s or not layout_names:
        raise MultiHyRLError("select needs at least one pi_0, one pi_1 and one layout")
    the_sets = load(ROOT / "authors" / "sets.npz" if sets == "authors" else sets)
    policies = {a: replace(load_policy(a), name="candidate") for a in dict.fromkeys(pi0s + pi1s)}
    sha = {a: read_sidecar(agent_path(a)).get("params_sha256") for a in policies}
    cases = [(layouts.load(n), Path(n).stem if n.endswith(".json") else n) for n in expand_layouts(layout_names)]

    groups = {name: [parse_attack(spec, layout) for spec in attacks] if attacks else [[SquareWave(*e) for e in noise]]
              for layout, name in cases}  # one batched evaluation per attack type
    rows = []
    pairs = [(a, b) for a in pi0s for b in pi1s]
    for a, b in tqdm(pairs, desc="select", unit="pair", disable=not progress):
        controller = HybridController(policies[a], policies[b], the_sets, name="candidate")
        row = {"pi0": a, "pi1": b, "failures": 0, "stuck": 0, "collision": 0, "out_of_bounds": 0,
               "pi0_sha256": sha[a], "pi1_sha256": sha[b]}
        for layout, name in cases:
            evs = [evaluate(controller, layout, group, for_layout(ics, layout), seed=seed, agent="candidate")
                   for group in groups[name]]
            f = report.failure_totals(ev.setting(i).outcome for ev in evs for i in range(len(ev.attacks)))
            row[f"failures:{name}"] = f["failures"]
            for k in ("failures", "stuck", "collision", "out_of_bounds"):
                row[k] += f[k]
        rows.append(row)
    return sorted(rows, key=lambda r: (r["failures"], r["collision"]))
