"""Figures: layouts with the image footprint, trajectories, sets, critical points, hybrid arcs.
Every figure has a title, axes in metres and a legend.

Matplotlib is imported lazily (`figures.pyplot`, the Agg backend), so nothing here slows down the hot paths.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from .config import PAPER, EnvConfig
from .figures import (
    MODE_COLOURS,
    OBSTACLE,
    OUTCOME_COLOURS_BY_LABEL,
    REFERENCE_COLOURS,
    SET_COLOURS,
    SETPOINT,
    pyplot,
    save_figure,
)
from .layouts import Layout
from .types import EpisodeOutcome


def plural(n: int, noun: str) -> str:
    """'1 obstacle', '2 obstacles' ('switch' -> 'switches')."""
    return f"{n} {noun}{'' if n == 1 else ('es' if noun.endswith(('s', 'sh', 'ch', 'x')) else 's')}"


def draw_obstacles(ax, layout: Layout, setpoint, t: float = 0.0, numbers: bool = False) -> None:
    """Grey discs for the obstacles and a star at p* (`figures.OBSTACLE`, `figures.SETPOINT`)."""
    plt = pyplot()
    for i, (c, r) in enumerate(zip(np.asarray(layout.centres_at(t)), np.asarray(layout.radii))):
        ax.add_patch(plt.Circle(tuple(c), float(r), color=OBSTACLE, zorder=2))
        if numbers:
            ax.text(c[0], c[1], str(i + 1), ha="center", va="center", fontsize=7, color="white", zorder=3)
    sp = np.asarray(setpoint)
    ax.plot(sp[0], sp[1], ls="", markersize=12, zorder=5, **SETPOINT)


def plot_layout(layout: Layout, setpoint, pose, out: str | Path, config: EnvConfig = PAPER) -> Path:
    """`multihyrl layout show`: the layout, p*, a sample pose with its image footprint, and that image."""
    from .env import observe

    plt = pyplot()
    p, theta = np.asarray(pose[0], np.float32), float(pose[1])
    vector, image = observe(layout, setpoint, p, theta, config=config)
    fig, (ax, ax_img) = plt.subplots(1, 2, figsize=(11, 5.2), gridspec_kw={"width_ratios": [1.35, 1]})
    draw_obstacles(ax, layout, setpoint, numbers=True)
    h = config.half_width
    corners = np.array([[h, h], [-h, h], [-h, -h], [h, -h], [h, h]])
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    square = p + corners @ rot.T
    ax.plot(square[:, 0], square[:, 1], color="gold", lw=1.5, zorder=4)
    ax.arrow(p[0], p[1], 0.6 * np.cos(theta), 0.6 * np.sin(theta), width=0.06, color="darkorange", zorder=6)
    b = config.world_bound
    ax.set(xlim=(-b, b), ylim=(-b, b), aspect="equal", xlabel="x [m]", ylabel="y [m]",
           title=f"{layout.name}: {plural(layout.n_obstacles, 'obstacle')}, "
                 f"p* = ({setpoint[0]:g}, {setpoint[1]:g})")
    ax.grid(alpha=0.3)
    ax_img.imshow(np.asarray(image), origin="lower", cmap="gray_r", extent=(-h, h, -h, h), vmin=0, vmax=1)
    ax_img.set(xlabel="body x (forward)", ylabel="body y (left)",
               title=f"image at p = ({p[0]:.2f}, {p[1]:.2f}), theta = {theta:.2f}\n"
                     f"e_p = {float(vector[0]):.2f}, e_theta = {float(vector[1]):.2f}")
    return save_figure(fig, out)


def plot_critical_points(result: dict, out: str | Path, layout: Layout | None = None) -> Path:
    """Critical-point panel: every iteration's marked points coloured by iteration, the final
    points in black, the obstacle and p* (the canonical setting)."""
    from . import layouts as L

    plt = pyplot()
    layout = layout or L.load("canonical")
    fig, ax = plt.subplots(figsize=(7, 4.2))
    draw_obstacles(ax, layout, layout.setpoint)
    history = result["history"]
    cmap = plt.get_cmap("viridis")
    for h in history:
        found = np.asarray(h["found"]).reshape(-1, 2)
        if len(found):
            ax.scatter(found[:, 0], found[:, 1], s=4, color=cmap(h["iteration"] / max(len(history) - 1, 1)),
                       alpha=0.6, zorder=3)
    cp = np.asarray(result["critical_points"])
    ax.scatter(cp[:, 0], cp[:, 1], s=14, color="k", marker="D", label=f"critical points ({len(cp)})", zorder=4)
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, len(history) - 1))
    fig.colorbar(sm, ax=ax, label="iteration")
    ax.set(xlim=(-6, 1), ylim=(-2, 2), aspect="equal", xlabel="x [m]", ylabel="y [m]",
           title="Algorithm 1 in the canonical setting: points of divergent pairs by iteration")
    ax.legend(loc="upper right", fontsize=8)
    return save_figure(fig, out)


def plot_pi_curve(rows: list[dict], out: str | Path, references: list[dict] = ()) -> Path:
    """MultiHyRL's failures against pi_0's training steps (`multihyrl reproduce`, stage pi_curve):
    all failures, those without noise and the collisions, of each row's episodes; each of
    `references` (other agents on the same episodes) is a horizontal line at its failures."""
    plt = pyplot()
    steps = np.array([r["steps"] for r in rows]) / 1e6
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.plot(steps, [r["failures"] for r in rows], "o-", label="failures, the four settings")
    ax.plot(steps, [r["failures_without_noise"] for r in rows], "s--", label="failures without noise")
    ax.plot(steps, [r["collision"] for r in rows], "x:", label="collisions")
    for i, ref in enumerate(references):
        ax.axhline(ref["failures"], color=REFERENCE_COLOURS[i % len(REFERENCE_COLOURS)], lw=1, alpha=0.7,
                   label=f"{ref['agent']}: {ref['failures']}")
    ax.set_yscale("symlog", linthresh=10)  # the first snapshots fail by the hundred, the last by a few
    ax.set(xlabel="pi_0 training steps (M)", ylabel=f"of {rows[0]['episodes']} episodes" if rows else "",
           title="MultiHyRL along pi_q's training, random layouts")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, out)


def plot_sets(sets, layout: Layout, setpoint, out: str | Path, resolution: float = 0.04, extent: float = 9.0) -> Path:
    """Figs. 4, 5, 7: at each world point, for the obstacle whose Voronoi cell it is nearest to,
    M^ext_{0,l} only, M^ext_{1,l} only and their overlap in `figures.SET_COLOURS`; Voronoi boundaries black."""
    import jax.numpy as jnp

    plt = pyplot()
    axis = np.arange(-extent, extent + 1e-9, resolution)
    gx, gy = np.meshgrid(axis, axis)
    pts = np.column_stack([gx.ravel(), gy.ravel()]).astype(np.float32)
    members = np.asarray(sets.members(layout, jnp.asarray(setpoint, jnp.float32), pts))  # (P, 2, N)
    nearest = np.argmin(np.linalg.norm(pts[:, None] - np.asarray(layout.centres)[None], axis=-1), axis=1)
    in0 = members[np.arange(len(pts)), 0, nearest]
    in1 = members[np.arange(len(pts)), 1, nearest]
    rgb = np.ones((len(pts), 3))
    rgb[in0 & ~in1], rgb[in1 & ~in0], rgb[in0 & in1] = SET_COLOURS
    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    ax.imshow(rgb.reshape(gx.shape + (3,)), origin="lower", extent=(-extent, extent, -extent, extent))
    if layout.n_obstacles > 1:
        ax.contour(gx, gy, nearest.reshape(gx.shape), levels=np.arange(layout.n_obstacles) + 0.5, colors="k",
                   linewidths=0.8)
    draw_obstacles(ax, layout, setpoint, numbers=True)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    ax.legend(handles=[Patch(color=SET_COLOURS[0], label="M^ext_0,l only"),
                       Patch(color=SET_COLOURS[1], label="M^ext_1,l only"),
                       Patch(color=SET_COLOURS[2], label="overlap"),
                       Patch(color=OBSTACLE, label="obstacle l"), Line2D([], [], ls="", ms=10, label="p*", **SETPOINT)],
              loc="lower left", fontsize=7, framealpha=0.9)
    ax.set(xlim=(-extent, extent), ylim=(-extent, extent), aspect="equal", xlabel="x [m]", ylabel="y [m]",
           title=f"{layout.name}: the extended sets of each point's nearest obstacle l\n"
                 "(black lines: Voronoi boundaries)")
    return save_figure(fig, out)


OUTCOME_COLOURS = {o: OUTCOME_COLOURS_BY_LABEL[o.label] for o in EpisodeOutcome if o.label in OUTCOME_COLOURS_BY_LABEL}
"""Trajectory colour by outcome (memoryless agents; `figures.OUTCOME_COLOURS_BY_LABEL`)."""


def attack_text(attack) -> str:
    """`eps_p = 0.2, eps_xi = 0` for the square wave of eq. 15, `kind: eps_p = ...` for other
    attacks with those magnitudes, else the attack's label."""
    from .sim.attacks import SearchAttack
    from .sim.noise import SquareWave, UniformNoise

    if isinstance(attack, SquareWave | UniformNoise | SearchAttack):
        text = f"eps_p = {float(attack.eps_p):g}, eps_xi = {float(attack.eps_xi):g}"
        return text if isinstance(attack, SquareWave) else f"{type(attack).__name__}: {text}"
    return attack.label


def _segments(trace_position, upto: int):
    """(k, 2, 2) line segments of a (K + 1, 2) trajectory's first `upto` holds."""
    p = trace_position[: upto + 1]
    return np.stack([p[:-1], p[1:]], axis=1)


PANEL_EXTENT = 8.0  # the half-width of Figs. 3 and 6's panels [m]; wider only when a path leaves it
PANEL_TITLE_CHARS = 62  # a panel's title (7 pt) is wrapped to its 3.8-inch width
SUPTITLE_CHARS_PER_INCH = 11  # the figure's heading (10 pt) is wrapped to the figure's width


def view_extent(points, minimum: float = PANEL_EXTENT, margin: float = 0.5) -> float:
    """Half-width of a square view centred on the origin that shows every point with `margin` to
    spare, and never less than `minimum` (so the paper's figures keep their frame)."""
    reach = float(np.max(np.abs(np.asarray(points)))) if np.size(points) else 0.0
    return max(minimum, reach + margin)


def draw_trajectories(ax, episodes, dt: float) -> float:
    """Every episode's trajectory: a hybrid agent's segments by the active q (`MODE_COLOURS`),
    a memoryless agent's whole path by its outcome (`OUTCOME_COLOURS`); x at starts, o at ends.
    Returns the largest |x| or |y| drawn, for `view_extent`."""
    from matplotlib.collections import LineCollection

    by_mode = "q_switches" in episodes.stats
    segments, colours = [], []
    for j in range(len(episodes.outcome)):
        k_end = max(1, min(int(np.ceil(float(episodes.time[j]) / dt)), episodes.trace.position.shape[1] - 1))
        seg = _segments(episodes.trace.position[j], k_end)
        segments.append(seg)
        if by_mode:
            colours += [MODE_COLOURS[int(q)] for q in episodes.trace.logic.q[j][:k_end]]
        else:
            colours += [OUTCOME_COLOURS[EpisodeOutcome(int(episodes.outcome[j]))]] * len(seg)
    ax.add_collection(LineCollection(np.concatenate(segments), colors=colours, linewidths=0.7, zorder=3))
    ax.plot(episodes.start[:, 0], episodes.start[:, 1], "x", color="k", ms=3, zorder=4)
    ax.plot(episodes.final_position[:, 0], episodes.final_position[:, 1], "o", mfc="none", color="k", ms=3,
            zorder=4)
    drawn = np.concatenate([np.concatenate(segments).reshape(-1, 2), np.asarray(episodes.start)[:, :2]])
    return float(np.max(np.abs(drawn)))


def _legend_handles(hybrid: bool, memoryless: bool):
    from matplotlib.lines import Line2D

    plt = pyplot()
    handles = [Line2D([], [], ls="", marker="x", color="k", label="start"),
               Line2D([], [], ls="", marker="o", mfc="none", color="k", label="end"),
               plt.Circle((0, 0), 1, color=OBSTACLE, label="obstacle"),
               Line2D([], [], ls="", ms=10, label="p*", **SETPOINT)]
    if hybrid:
        handles += [Line2D([], [], color=c, label=f"hybrid: pi_{q} active") for q, c in enumerate(MODE_COLOURS)]
    if memoryless:
        handles += [Line2D([], [], color=c, label=f"policy: {o.label}") for o, c in OUTCOME_COLOURS.items()]
    return handles


def plot_evaluations(evaluations, out: str | Path, titles: list[str] | None = None, ncols: int | None = None,
                     title: str | None = None) -> Path:
    """Trajectory panels in the style of Figs. 3 and 6: one panel per (evaluation, setting), with
    every outcome class counted in its title and one legend for the figure."""
    plt = pyplot()
    panels = [(ev, i) for ev in evaluations for i in range(len(ev.attacks))]
    ncols = ncols or len(evaluations[0].attacks)
    nrows = int(np.ceil(len(panels) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.8 * ncols, 4.2 * nrows + 0.9), squeeze=False)
    kinds, reach = set(), 0.0
    for n, (ev, i) in enumerate(panels):
        ax = axes[n // ncols][n % ncols]
        arr = ev.setting(i)
        if arr.trace is None:
            raise ValueError("plotting needs trajectories: evaluate with SimConfig(record_trajectory=True)")
        kinds.add("q_switches" in arr.stats)
        draw_obstacles(ax, ev.layout, ev.layout.setpoint)
        reach = max(reach, draw_trajectories(ax, arr, PAPER.dt))
        c = ev.counts(i)
        label = titles[n] if titles else f"{ev.agent}, {ev.layout.name}"
        label = textwrap.fill(f"{label}; {attack_text(ev.attacks[i])}", PANEL_TITLE_CHARS, break_on_hyphens=False)
        ax.set_title(f"{label}\nreached {c['reached']}, settled {c['settled']}, "
                     f"stuck {c['stuck']}, collision {c['collision']}, out_of_bounds {c['out_of_bounds']}",
                     fontsize=7)
        ax.set_xlabel("x [m]", fontsize=7)
        ax.set_ylabel("y [m]", fontsize=7)
        ax.tick_params(labelsize=6)
    half = view_extent(reach)  # one frame for every panel, so that they compare at a glance
    for n in range(len(panels)):
        axes[n // ncols][n % ncols].set(xlim=(-half, half), ylim=(-half, half), aspect="equal")
    for n in range(len(panels), nrows * ncols):
        axes[n // ncols][n % ncols].axis("off")
    handles = _legend_handles(True in kinds, False in kinds)
    columns = min(len(handles), 2 * ncols + 1)
    fig.legend(handles=handles, loc="lower center", ncol=columns, fontsize=7, frameon=False)
    heading = textwrap.fill(title or "Closed-loop trajectories under observation noise (sample-and-hold, App. B.4)",
                            int(SUPTITLE_CHARS_PER_INCH * fig.get_figwidth()))
    fig.suptitle(heading, fontsize=10)
    legend_inches = 0.22 * int(np.ceil(len(handles) / columns)) + 0.1
    heading_inches = 0.18 * heading.count("\n")
    fig.tight_layout(rect=(0, legend_inches / fig.get_figheight(), 1, 0.98 - heading_inches / fig.get_figheight()),
                     h_pad=1.5)
    return save_figure(fig, out, tight=False)


def plot_hybrid_arc(ev, out: str | Path, setting: int = 0, episode: int = 0) -> Path:
    """One hybrid episode: the trajectory coloured by the active policy (pi_0 blue, pi_1 green)
    and q(t, j), lambda(t, j) against time (the value after each sample's jump)."""
    plt = pyplot()
    arr = ev.setting(setting)
    if arr.trace is None or "q_switches" not in arr.stats:
        raise ValueError("plotting a hybrid arc needs a hybrid controller and record_trajectory=True")
    q = arr.trace.logic.q[episode]
    lam = arr.trace.logic.lam[episode]
    dt = PAPER.dt
    k_end = int(np.ceil(float(arr.time[episode]) / dt))
    fig = plt.figure(figsize=(11, 4.8))
    ax = fig.add_subplot(1, 2, 1)
    draw_obstacles(ax, ev.layout, ev.layout.setpoint, numbers=True)
    import jax

    half = view_extent(draw_trajectories(ax, jax.tree_util.tree_map(lambda x: x[episode:episode + 1], arr), dt))
    ax.legend(handles=_legend_handles(True, False), fontsize=7, loc="lower left")
    ax.set(xlim=(-half, half), ylim=(-half, half), aspect="equal", xlabel="x [m]", ylabel="y [m]",
           title=f"{ev.agent} on {ev.layout.name}, {attack_text(ev.attacks[setting])}: "
                 f"{EpisodeOutcome(int(arr.outcome[episode])).label}")
    t = dt * np.arange(min(k_end, len(q)))
    ax1 = fig.add_subplot(2, 2, 2)
    ax1.step(t, q[:len(t)], where="post")
    qs, ls = int(arr.stats["q_switches"][episode]), int(arr.stats["lambda_switches"][episode])
    ax1.set(ylabel="q", yticks=[0, 1], title=f"{plural(qs, 'q switch')}, {plural(ls, 'lambda switch')}")
    ax2 = fig.add_subplot(2, 2, 4, sharex=ax1)
    ax2.step(t, lam[:len(t)] + 1, where="post", color="k")
    ax2.set(ylabel="lambda (obstacle)", xlabel="t [s]", yticks=range(1, ev.layout.n_obstacles + 1))
    for a in (ax1, ax2):
        a.grid(alpha=0.3)
    return save_figure(fig, out)
