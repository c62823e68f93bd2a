"""Figures: layouts with the image footprint, and an RGB rasteriser for `render()`.

Matplotlib is imported lazily (the Agg backend), so nothing here slows down the hot paths.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .config import PAPER, EnvConfig
from .layouts import Layout


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, out: str | Path, dpi: int = 110) -> Path:
    """tight_layout, create the folder, write the PNG, close the figure."""
    plt = _pyplot()
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


def render_rgb(layout: Layout, setpoint, pose=None, config: EnvConfig = PAPER, size: int = 400, t: float = 0.0):
    """An RGB uint8 (size, size, 3) picture of the world: obstacles grey, p* red, vehicle orange,
    its bird's-eye-view square yellow (the Gymnasium `render()`)."""
    b = config.world_bound
    axis = np.linspace(-b, b, size)
    x, y = np.meshgrid(axis, axis[::-1])
    rgb = np.full((size, size, 3), 255, np.uint8)
    centres = np.asarray(layout.centres_at(t))
    for c, r in zip(centres, np.asarray(layout.radii)):
        rgb[(x - c[0]) ** 2 + (y - c[1]) ** 2 < r**2] = (128, 128, 128)
    sp = np.asarray(setpoint)
    rgb[(x - sp[0]) ** 2 + (y - sp[1]) ** 2 < (3 * 2 * b / size) ** 2] = (220, 0, 0)
    if pose is not None:
        p, theta = np.asarray(pose[0]), float(pose[1])
        cos, sin = np.cos(theta), np.sin(theta)
        bx = cos * (x - p[0]) + sin * (y - p[1])
        by = -sin * (x - p[0]) + cos * (y - p[1])
        h = config.half_width
        edge = 2 * 2 * b / size
        on_square = (np.maximum(np.abs(bx), np.abs(by)) <= h) & (np.maximum(np.abs(bx), np.abs(by)) > h - edge)
        rgb[on_square] = (230, 190, 0)
        body = (bx > -0.3) & (bx < 0.3) & (np.abs(by) < 0.5 * (0.3 - bx))
        rgb[body] = (255, 120, 0)
    return rgb


def draw_obstacles(ax, layout: Layout, setpoint, t: float = 0.0, numbers: bool = False) -> None:
    """Grey discs for the obstacles and a red star at p* (the paper's convention)."""
    plt = _pyplot()
    for i, (c, r) in enumerate(zip(np.asarray(layout.centres_at(t)), np.asarray(layout.radii))):
        ax.add_patch(plt.Circle(tuple(c), float(r), color="0.5", zorder=2))
        if numbers:
            ax.text(c[0], c[1], str(i + 1), ha="center", va="center", fontsize=7, color="white", zorder=3)
    sp = np.asarray(setpoint)
    ax.plot(sp[0], sp[1], "*", color="red", markersize=12, zorder=5)


def plot_layout(layout: Layout, setpoint, pose, out: str | Path, config: EnvConfig = PAPER) -> Path:
    """`multihyrl layout show`: the layout, p*, a sample pose with its image footprint, and that image."""
    from .env import observe

    plt = _pyplot()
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
    ax.set(xlim=(-b, b), ylim=(-b, b), aspect="equal", xlabel="x", ylabel="y",
           title=f"{layout.name}: {layout.n_obstacles} obstacles, p* = ({setpoint[0]:g}, {setpoint[1]:g})")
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

    plt = _pyplot()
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
    ax.set(xlim=(-6, 1), ylim=(-2, 2), aspect="equal", xlabel="x", ylabel="y",
           title="Algorithm 1: divergent pairs' points by iteration")
    ax.legend(loc="upper right", fontsize=8)
    return save_figure(fig, out)


def plot_sets(sets, layout: Layout, setpoint, out: str | Path, resolution: float = 0.04, extent: float = 9.0) -> Path:
    """Figs. 4, 5, 7: at each world point, for the obstacle whose Voronoi cell it is nearest to,
    M^ext_{0,l} only blue, M^ext_{1,l} only green, their overlap red; Voronoi boundaries black."""
    import jax.numpy as jnp

    plt = _pyplot()
    axis = np.arange(-extent, extent + 1e-9, resolution)
    gx, gy = np.meshgrid(axis, axis)
    pts = np.column_stack([gx.ravel(), gy.ravel()]).astype(np.float32)
    members = np.asarray(sets.members(layout, jnp.asarray(setpoint, jnp.float32), pts))  # (P, 2, N)
    nearest = np.argmin(np.linalg.norm(pts[:, None] - np.asarray(layout.centres)[None], axis=-1), axis=1)
    in0 = members[np.arange(len(pts)), 0, nearest]
    in1 = members[np.arange(len(pts)), 1, nearest]
    rgb = np.ones((len(pts), 3))
    rgb[in0 & ~in1] = (0.55, 0.7, 1.0)
    rgb[in1 & ~in0] = (0.55, 0.9, 0.55)
    rgb[in0 & in1] = (1.0, 0.5, 0.5)
    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    ax.imshow(rgb.reshape(gx.shape + (3,)), origin="lower", extent=(-extent, extent, -extent, extent))
    if layout.n_obstacles > 1:
        ax.contour(gx, gy, nearest.reshape(gx.shape), levels=np.arange(layout.n_obstacles) + 0.5, colors="k",
                   linewidths=0.8)
    draw_obstacles(ax, layout, setpoint, numbers=True)
    ax.set(xlim=(-extent, extent), ylim=(-extent, extent), aspect="equal",
           title=f"{layout.name}: M_0,l (blue), M_1,l (green), overlap (red)")
    return save_figure(fig, out)


def plot_hybrid_arc(ev, out: str | Path, setting: int = 0, episode: int = 0) -> Path:
    """One hybrid episode: the trajectory coloured by the active policy (pi_0 blue, pi_1 green)
    and q(t, j), lambda(t, j) against time (the value after each sample's jump)."""
    plt = _pyplot()
    arr = ev.setting(setting)
    if "logic_trace" not in arr:
        raise ValueError("plotting a hybrid arc needs a hybrid controller and record_trajectory=True")
    traj = arr["trajectory"][episode]
    q = arr["logic_trace"]["q"][episode]
    lam = arr["logic_trace"]["lambda"][episode]
    dt = 0.05
    k_end = int(np.ceil(float(arr["time"][episode]) / dt))
    fig = plt.figure(figsize=(11, 4.6))
    ax = fig.add_subplot(1, 2, 1)
    draw_obstacles(ax, ev.layout, ev.layout.setpoint, numbers=True)
    for k in range(min(k_end, len(q))):
        ax.plot(traj[k:k + 2, 0], traj[k:k + 2, 1], color="tab:blue" if q[k] == 0 else "tab:green", lw=1.6)
    ax.plot(*traj[0], "x", color="k")
    ax.plot(*arr["final_position"][episode], "o", mfc="none", color="k")
    ax.set(xlim=(-8, 8), ylim=(-8, 8), aspect="equal",
           title=f"{ev.agent} on {ev.layout.name}, {ev.attacks[setting].label}: "
                 f"{['running', 'reached', 'settled', 'stuck', 'collision', 'out of bounds'][int(arr['outcome'][episode])]}"
                 "\npi_0 (q = 0) blue, pi_1 (q = 1) green")
    t = dt * np.arange(min(k_end, len(q)))
    ax1 = fig.add_subplot(2, 2, 2)
    ax1.step(t, q[:len(t)], where="post")
    ax1.set(ylabel="q", yticks=[0, 1], title=f"{int(arr['q_switches'][episode])} q switches, "
                                             f"{int(arr['lambda_switches'][episode])} lambda switches")
    ax2 = fig.add_subplot(2, 2, 4, sharex=ax1)
    ax2.step(t, lam[:len(t)] + 1, where="post", color="tab:red")
    ax2.set(ylabel="lambda (obstacle)", xlabel="t [s]", yticks=range(1, ev.layout.n_obstacles + 1))
    for a in (ax1, ax2):
        a.grid(alpha=0.3)
    return save_figure(fig, out)
