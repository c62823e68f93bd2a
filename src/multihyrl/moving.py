"""App. C.1: moving obstacles with a switching set point (`multihyrl experiment fig8`).

The `moving` layout: two obstacles of radius 0.5 about (-1.5, 0) and (1.5, 0) moving vertically,
y_i(t) = c_y + sin(2 pi t / 12 + phi_i), phi = (0, pi/2); p* alternates between (3, 0.1) and
(-3, -0.1) every 10 s (docs/METHOD.md §13). Runs do not end at p*: they end at a collision, on
leaving the world, or at the horizon, and every 10-s window of p* counts as an arrival if the
vehicle enters the 0.1-ball of that window's p* within it. Both agents get the same noise
signal (the square wave of eq. 15 is deterministic).

Beyond the paper's single run (from (-8/3, 0) facing +x), a seeded batch of random starts in
free space within 4 m of the origin measures collision and arrival rates with Wilson intervals.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import layouts, report
from .config import EVAL, PAPER, EnvConfig, samples_of
from .figures import pyplot, save_figure
from .sim import SimConfig, SquareWave, evaluate
from .sim.ics import free


@dataclass(frozen=True)
class MovingConfig:
    """The App. C.1 experiment's settings."""

    layout: str = "moving"
    seconds: float = 60.0  # six set-point windows of 10 s
    start_radius: float = 4.0  # random starts within this distance of the origin
    start_clearance: float = 0.5  # ... at least this far from every obstacle boundary at t = 0
    fig8_start: tuple[float, float, float] = (-8.0 / 3.0, 0.0, 0.0)  # the paper's run: facing +x
    fig8_seconds: float = 40.0  # drawn and animated (the batch's 60 s are in fig8.json)
    frame_times: tuple[float, ...] = (2.0, 8.0, 15.0, 22.0, 30.0, 36.4)  # still frames of fig8.png, s
    gif_fps: float = 5.0

    @property
    def samples(self) -> int:
        return samples_of(self.seconds)


def random_starts(layout, n: int, seed: int, cfg: MovingConfig = MovingConfig()) -> np.ndarray:
    """n starts (x, y, theta): uniform in the disc of radius `start_radius` about the origin, at
    least `start_clearance` from every obstacle boundary at t = 0, inside the world, uniform heading."""
    rng = np.random.default_rng(seed)
    found = np.zeros((0, 3), np.float32)
    centres, radii = np.asarray(layout.centres_at(0.0)), np.asarray(layout.radii)
    while len(found) < n:
        r = cfg.start_radius * np.sqrt(rng.uniform(size=4 * n))
        a = rng.uniform(-np.pi, np.pi, size=4 * n)
        xy = np.column_stack([r * np.cos(a), r * np.sin(a)])
        gap = np.min(np.linalg.norm(xy[:, None] - centres[None], axis=-1) - radii, axis=1)
        cand = np.column_stack([xy, rng.uniform(-np.pi, np.pi, size=4 * n)]).astype(np.float32)
        found = np.concatenate([found, cand[(gap > cfg.start_clearance) & free(layout, cand, EVAL)]])
    return found[:n]


def _clip(track, samples: int):
    """The first `samples` samples of a recorded track."""
    from dataclasses import replace

    hybrid = track.q is not None
    return replace(track, position=track.position[:samples + 1], heading=track.heading[:samples + 1],
                   end_sample=min(track.end_sample, samples), q=track.q[:samples] if hybrid else None,
                   lam=track.lam[:samples] if hybrid else None)


def run_records(ev, period: float, settle_radius: float = EVAL.half_width, first: int = 0) -> list[dict]:
    """Per run (one setting of `ev`): collision time and obstacle, arrivals and times to arrival
    per set-point window, windows that ended within the settle radius w_bev / 2 of their p*
    (Fig. 6's `settled`, for windows the run completed), minimum clearance, q / lambda switches.
    Episodes before `first` are left out (the paper's run, drawn but not counted)."""
    from .sim.evaluate import switch_counts

    rows = []
    for i, attack in enumerate(ev.attacks):
        arr = ev.setting(i)
        for j in range(first, ev.n_starts):
            end = float(arr.time[j])
            outcome = report.outcome_label(arr.outcome[j])
            windows = [w for w in range(arr.arrival_time.shape[1]) if w * period < end]
            arrived = [w for w in windows if math.isfinite(float(arr.arrival_time[j, w]))]
            settled = [w for w in windows if (w + 1) * period <= end + 1e-6
                       and float(arr.window_distance[j, w]) <= settle_radius]
            row = {"agent": ev.agent, "eps_p": float(attack.eps_p), "eps_xi": float(attack.eps_xi),
                   "start": [round(float(v), 4) for v in arr.start[j]], "outcome": outcome, "end_time": end,
                   "collision": ({"time": end, "obstacle": int(arr.hit_obstacle[j]) + 1}
                                 if outcome == "collision" else None),
                   "windows": len(windows), "arrivals": len(arrived), "settled_windows": len(settled),
                   "time_to_arrival": {str(w + 1): round(float(arr.arrival_time[j, w]) - w * period, 4)
                                       for w in arrived},
                   "min_clearance": float(arr.min_clearance[j])}
            for k in switch_counts(arr):
                row[k] = int(arr.stats[k][j])
            rows.append(row)
    return rows


def summarise(rows: list[dict]) -> list[dict]:
    """Per agent and noise setting: runs, runs with a collision, arrival rate over windows, mean
    time to arrival; rates with Wilson 95% intervals, the mean time with a normal 95% interval."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["agent"], r["eps_p"], r["eps_xi"]), []).append(r)
    out = []
    for (agent, ep, exi), rs in groups.items():
        n = len(rs)
        collided = sum(r["collision"] is not None for r in rs)
        windows, arrivals = sum(r["windows"] for r in rs), sum(r["arrivals"] for r in rs)
        settled = sum(r["settled_windows"] for r in rs)
        times = np.array([t for r in rs for t in r["time_to_arrival"].values()])
        half = 1.96 * times.std(ddof=1) / math.sqrt(len(times)) if len(times) > 1 else math.nan
        row = {"agent": agent, "eps_p": ep, "eps_xi": exi, "runs": n, "collision_runs": collided,
               "collision_rate": round(collided / n, 4),
               "collision_ci95": [round(v, 4) for v in report.wilson_interval(collided, n)],
               "out_of_bounds_runs": sum(r["outcome"] == "out_of_bounds" for r in rs),
               "windows": windows, "arrivals": arrivals, "arrival_rate": round(report.fraction(arrivals, windows), 4),
               "arrival_ci95": [round(v, 4) for v in report.wilson_interval(arrivals, windows)],
               "settled_windows": settled, "settled_rate": round(report.fraction(settled, windows), 4),
               "settled_ci95": [round(v, 4) for v in report.wilson_interval(settled, windows)],
               "mean_time_to_arrival": round(float(times.mean()), 3) if len(times) else None,
               "time_to_arrival_ci95": ([round(float(times.mean()) - half, 3), round(float(times.mean()) + half, 3)]
                                        if len(times) > 1 else None),
               "min_clearance": round(min(r["min_clearance"] for r in rs), 4)}
        for k in ("q_switches", "lambda_switches"):
            if k in rs[0]:
                row[f"mean_{k}"] = round(float(np.mean([r[k] for r in rs])), 2)
        out.append(row)
    return out


def _table_rows(summary: list[dict]) -> list[dict]:
    def ci(v):
        return f"[{v[0]:.3f}, {v[1]:.3f}]" if v else ""

    return [{"agent": s["agent"], "eps_p": s["eps_p"], "eps_xi": s["eps_xi"], "runs": s["runs"],
             "collision runs": s["collision_runs"], "collision 95% CI": ci(s["collision_ci95"]),
             "arrivals / windows": f"{s['arrivals']} / {s['windows']}", "arrival rate": s["arrival_rate"],
             "arrival 95% CI": ci(s["arrival_ci95"]),
             "windows ended within 1 m": f"{s['settled_windows']} ({s['settled_rate']:.3f})",
             "mean time to arrival [s]": s["mean_time_to_arrival"],
             "min clearance [m]": s["min_clearance"], "mean q switches": s.get("mean_q_switches", ""),
             "mean lambda switches": s.get("mean_lambda_switches", "")} for s in summary]


def fig8(out: str | Path, agents: tuple[str, ...] = ("normal", "hybrid"), seed: int = 0, runs: int = 200,
         noise=((0.0, 0.0), (0.2, 0.0)), progress: bool = True, cfg: MovingConfig = MovingConfig(),
         env: EnvConfig = EVAL) -> dict:
    """App. C.1 / Fig. 8: the paper's run (still frames and a GIF) and a batch of `runs` random
    starts per agent and noise setting; `env` is the simulation's environment."""
    from tqdm import tqdm

    from .agents import make_controller
    from .animate import FrameDrawer, focused_set_masks, frame_samples, tracks_from, write_animation

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    layout = layouts.load(cfg.layout)
    schedule = layout.schedule()
    attacks = [SquareWave(*e) for e in noise]
    t0 = time.perf_counter()
    # one batch per agent: the paper's start first (drawn, not counted), then the random starts
    starts = np.concatenate([np.array([cfg.fig8_start], np.float32), random_starts(layout, runs, seed, cfg)])
    batch_cfg = SimConfig(horizon=max(cfg.samples, samples_of(cfg.fig8_seconds)), stop_at_setpoint=False,
                          record_trajectory=True, env=env)
    evaluations = []
    for agent in tqdm(agents, desc="fig8 batch", unit="agent", disable=not progress):
        evaluations.append(evaluate(make_controller(agent), layout, attacks, starts, seed=seed, agent=agent,
                                    cfg=batch_cfg))
    rows = [r for ev in evaluations for r in run_records(ev, schedule.period, first=1)]
    summary = summarise(rows)
    # the paper's run (Fig. 8: eps_p = 0.2), the first episode of the eps_p = 0.2 setting
    settings = [tuple(float(v) for v in e) for e in noise]
    shown = settings.index((0.2, 0.0)) if (0.2, 0.0) in settings else 0
    run_samples = samples_of(cfg.fig8_seconds)
    tracks = [_clip(tr, run_samples) for tr in tracks_from(evaluations, setting=shown, episode=0)]
    hybrid = next((i for i, tr in enumerate(tracks) if tr.q is not None), None)
    sets = make_controller(agents[hybrid]).sets if hybrid is not None else None
    figure = _still_frames(layout, schedule, tracks, sets, hybrid, cfg, out / "fig8.png")
    frames = frame_samples(run_samples, cfg.gif_fps)
    masks = (focused_set_masks(sets, layout, schedule, frames, tracks[hybrid].lam, 6.0, 120)
             if hybrid is not None else None)
    drawer = FrameDrawer(layout, schedule, tracks, extent=6.0,
                         title="App. C.1 (Fig. 8): moving obstacles, switching p*, eps_p = 0.2, eps_xi = 0")
    gif = write_animation(drawer, frames, out / "fig8.gif", cfg.gif_fps, masks, progress)
    seconds = time.perf_counter() - t0
    doc = {"experiment": "fig8", "layout": cfg.layout, "agents": list(agents), "seed": seed, "runs": runs,
           "fig8_run": {a: run_records(ev, schedule.period)[shown * ev.n_starts] for a, ev in zip(agents, evaluations)},
           "noise": [list(e) for e in noise], "config": cfg.__dict__, "seconds": seconds, "summary": summary,
           "runs_detail": rows}
    report.write_json(doc, out / "fig8.json")
    (out / "fig8.md").write_text(report.markdown_table(_table_rows(summary)) + "\n")
    return {"figure": str(figure), "gif": str(gif), "table": str(out / "fig8.md"), "json": str(out / "fig8.json"),
            "csv": str(report.write_csv(_table_rows(summary), out / "fig8.csv")), "seconds": seconds,
            "episodes": len(rows) + len(agents) * len(noise), "rows": summary}


def _still_frames(layout, schedule, tracks, sets, hybrid, cfg: MovingConfig, path: Path) -> Path:
    """Fig. 8's still frames: both vehicles, their squares, the current p*, and MultiHyRL's focused sets."""
    from .animate import FrameDrawer, focused_set_masks

    plt = pyplot()
    samples = np.array([int(round(t / PAPER.dt)) for t in cfg.frame_times])
    masks = (focused_set_masks(sets, layout, schedule, samples, tracks[hybrid].lam, 6.0, 160)
             if hybrid is not None else None)
    cols = 3
    rows = int(np.ceil(len(samples) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.3 * rows), squeeze=False)
    for n, k in enumerate(samples):
        ax = axes[n // cols][n % cols]
        drawer = FrameDrawer(layout, schedule, tracks, extent=6.0, ax=ax, title=f"t = {k * PAPER.dt:.1f} s")
        drawer.draw(int(k), None if masks is None else masks[n])
    for n in range(len(samples), rows * cols):
        axes[n // cols][n % cols].axis("off")
    fig.suptitle("App. C.1 (Fig. 8): moving obstacles and a switching p*, eps_p = 0.2, eps_xi = 0; shaded: "
                 "MultiHyRL's focused M^ext_0 (blue), M^ext_1 (green), overlap (red)", fontsize=9)
    return save_figure(fig, path)
