"""Animations and still frames of recorded runs (`multihyrl animate`, `experiment fig8`).

Frames are drawn from the trajectory the batched simulator recorded (`sim.Trace`): one
simulation, then drawing; nothing is simulated again per frame. Each vehicle is an oriented
triangle with its bird's-eye-view square and its trail; obstacles are drawn where they are at
that frame, p* where it is at that frame (App. C.1 switches it), and for a hybrid agent the two
extended sets M^ext_{0,l}, M^ext_{1,l} of its focused obstacle l are shaded, with q and lambda
written in a corner. GIFs need only Pillow; MP4 needs the optional `imageio[ffmpeg]` extra.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import PAPER, EnvConfig
from .errors import MultiHyRLError
from .figures import OBSTACLE, SET_COLOURS, SETPOINT, agent_colours, pyplot
from .layouts import Layout, SetpointSchedule


@dataclass(frozen=True)
class Track:
    """One vehicle's recorded run, K samples (as `sim.Trace` holds it, one episode)."""

    name: str
    position: np.ndarray  # (K + 1, 2)
    heading: np.ndarray  # (K + 1,)
    end_sample: int  # samples until the episode ended (K if it ran to the horizon)
    q: np.ndarray | None = None  # (K,) active policy after each sample's jump, hybrid only
    lam: np.ndarray | None = None  # (K,) focused obstacle (0-based), hybrid only


def tracks_from(evaluations, setting: int = 0, episode: int = 0, dt: float = PAPER.dt) -> list[Track]:
    """One `Track` per evaluation (each recorded with `SimConfig(record_trajectory=True)`)."""
    tracks = []
    for ev in evaluations:
        arr = ev.setting(setting)
        if arr.trace is None:
            raise ValueError("animating needs trajectories: evaluate with SimConfig(record_trajectory=True)")
        hybrid = "q_switches" in arr.stats
        k = arr.trace.action.shape[1]
        end = min(k, int(np.ceil(float(arr.time[episode]) / dt - 1e-6)))
        tracks.append(Track(name=ev.agent, position=arr.trace.position[episode], heading=arr.trace.heading[episode],
                            end_sample=end, q=arr.trace.logic.q[episode] if hybrid else None,
                            lam=arr.trace.logic.lam[episode] if hybrid else None))
    return tracks


def focused_set_masks(sets, layout: Layout, schedule: SetpointSchedule, frames: np.ndarray, lam: np.ndarray,
                      extent: float, resolution: int, dt: float = PAPER.dt) -> np.ndarray:
    """bool (F, 2, R, R): M^ext_{0,l}, M^ext_{1,l} of the focused obstacle l = lam[k] at each frame's
    sample k, on an R x R raster over [-extent, extent]^2, in one batched call."""
    import jax
    import jax.numpy as jnp

    axis = np.linspace(-extent, extent, resolution, dtype=np.float32)
    gx, gy = np.meshgrid(axis, axis)
    points = jnp.asarray(np.column_stack([gx.ravel(), gy.ravel()]))

    @jax.jit
    def masks(t, focus):
        p_star = schedule.at(t)
        return jnp.stack([sets.contains(layout, p_star, q, focus, points, t) for q in (0, 1)])

    times = jnp.asarray(frames * dt, jnp.float32)
    focus = jnp.asarray(lam[np.minimum(frames, len(lam) - 1)], jnp.int32)
    out = jax.lax.map(lambda args: masks(*args), (times, focus))
    return np.asarray(out).reshape(len(frames), 2, resolution, resolution)


class FrameDrawer:
    """One figure whose artists are updated in place for each frame (fast: no re-plotting)."""

    def __init__(self, layout: Layout, schedule: SetpointSchedule, tracks: list[Track], extent: float = 8.0,
                 config: EnvConfig = PAPER, title: str = "", size: float = 5.2, ax=None):

        plt = pyplot()
        self.layout, self.schedule, self.tracks, self.config = layout, schedule, tracks, config
        if ax is None:
            self.fig, self.ax = plt.subplots(figsize=(size, size))
        else:
            self.fig, self.ax = ax.figure, ax
        ax = self.ax
        ax.set(xlim=(-extent, extent), ylim=(-extent, extent), aspect="equal", xlabel="x [m]", ylabel="y [m]")
        self.shade = ax.imshow(np.zeros((2, 2, 4)), extent=(-extent, extent, -extent, extent), origin="lower",
                               zorder=1, interpolation="nearest")
        self.obstacles = [plt.Circle((0, 0), float(r), color=OBSTACLE, zorder=2) for r in np.asarray(layout.radii)]
        for c in self.obstacles:
            ax.add_patch(c)
        (self.target,) = ax.plot([], [], ls="", ms=13, zorder=6, label="p*", **SETPOINT)
        self.trails, self.bodies, self.squares = [], [], []
        for tr, colour in zip(tracks, agent_colours([tr.name for tr in tracks])):
            (trail,) = ax.plot([], [], color=colour, lw=1.2, zorder=3, label=tr.name)
            body = plt.Polygon(np.zeros((3, 2)), closed=True, color=colour, zorder=5)
            square = plt.Polygon(np.zeros((4, 2)), closed=True, fill=False, ec=colour, ls="--", lw=1, zorder=4)
            ax.add_patch(body)
            ax.add_patch(square)
            self.trails.append(trail)
            self.bodies.append(body)
            self.squares.append(square)
        self.clock = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=8, zorder=7,
                             bbox=dict(fc="white", ec="0.7", alpha=0.85))
        ax.legend(loc="lower right", fontsize=7, framealpha=0.85)
        if title:
            ax.set_title(title, fontsize=9)

    def draw(self, k: int, masks: np.ndarray | None = None) -> None:
        """Update every artist to sample k (time k dt); `masks` (2, R, R) shades M^ext_{0,l} / M^ext_{1,l}."""
        dt, h = self.config.dt, self.config.half_width
        t = k * dt
        for circle, c in zip(self.obstacles, np.asarray(self.layout.centres_at(t))):
            circle.center = tuple(c)
        self.target.set_data(*np.asarray(self.schedule.at(t))[:, None])
        lines = [f"t = {t:5.2f} s"]
        for tr, trail, body, square in zip(self.tracks, self.trails, self.bodies, self.squares):
            j = min(k, tr.end_sample)
            p, th = tr.position[j], float(tr.heading[j])
            trail.set_data(tr.position[:j + 1, 0], tr.position[:j + 1, 1])
            rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
            body.set_xy(p + np.array([[0.35, 0.0], [-0.25, 0.2], [-0.25, -0.2]]) @ rot.T)
            square.set_xy(p + np.array([[h, h], [-h, h], [-h, -h], [h, -h]]) @ rot.T)
            if tr.q is not None:
                i = min(max(j - 1, 0), len(tr.q) - 1)
                lines.append(f"{tr.name}: q = {int(tr.q[i])}, lambda = {int(tr.lam[i]) + 1}")
        self.clock.set_text("\n".join(lines))
        if masks is not None:
            rgba = np.zeros(masks.shape[1:] + (4,), np.float32)
            only0, only1, both = masks[0] & ~masks[1], masks[1] & ~masks[0], masks[0] & masks[1]
            rgba[only0], rgba[only1], rgba[both] = ((*c, 0.55) for c in SET_COLOURS)
            self.shade.set_data(rgba)

    def pixels(self) -> np.ndarray:
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()


def write_animation(drawer: FrameDrawer, frames: np.ndarray, out: str | Path, fps: float,
                    masks: np.ndarray | None = None, progress: bool = True) -> Path:
    """Draw `frames` (sample indices) and write a GIF (Pillow) or an MP4 (imageio's ffmpeg plugin)."""
    from tqdm import tqdm

    out = Path(out)
    kind = out.suffix.lower()
    if kind not in (".gif", ".mp4"):
        raise MultiHyRLError(f"--out {out}: an animation is a .gif or an .mp4 file")
    writer = None
    if kind == ".mp4":
        try:
            import imageio.v2 as imageio

            writer = imageio.get_writer(out, fps=fps, codec="libx264", macro_block_size=1)
        except (ImportError, ValueError, RuntimeError) as exc:
            raise MultiHyRLError(f"writing MP4 needs imageio with its ffmpeg plugin ({exc}); install it with "
                                 "`pip install 'multihyrl[video]'` (or `pip install imageio[ffmpeg]`), "
                                 "or write a .gif") from None
    out.parent.mkdir(parents=True, exist_ok=True)
    images = []
    for n, k in enumerate(tqdm(frames, desc=f"drawing {out.name}", unit="frame", disable=not progress)):
        drawer.draw(int(k), None if masks is None else masks[n])
        pixels = drawer.pixels()
        if writer is not None:
            writer.append_data(pixels)
        else:
            images.append(pixels)
    if writer is not None:
        writer.close()
    else:
        from PIL import Image

        pil = [Image.fromarray(p).quantize(colors=64, method=Image.Quantize.MEDIANCUT) for p in images]
        pil[0].save(out, save_all=True, append_images=pil[1:], duration=int(round(1000 / fps)), loop=0,
                    optimize=True)

    pyplot().close(drawer.fig)
    return out


def frame_samples(n_samples: int, fps: float, dt: float = PAPER.dt) -> np.ndarray:
    """Sample indices of the frames of a run of n_samples at `fps` frames per second of run time
    (one per sample at 20 fps with dt = 0.05), the start and the last sample included."""
    step = max(1, int(round(1.0 / (fps * dt))))
    return np.unique(np.append(np.arange(0, n_samples + 1, step), n_samples))
