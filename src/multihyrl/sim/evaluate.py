"""`evaluate`: many starts x many attack settings of one controller on one layout, one jitted call.

Returns the JSON document of `multihyrl evaluate` (docs/CLI.md) plus the raw arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..layouts import Layout
from .noise import Attack, SquareWave, stack
from .simulate import COUNTED, OUTCOME_NAMES, SimConfig, simulate


@partial(jax.jit, static_argnames=("cfg",))
def _simulate_jit(controller, layout, setpoint, starts, attack, keys, cfg):
    return simulate(controller, layout, setpoint, starts, attack, keys, cfg)


def episode_keys(seed: int, n_starts: int, n_settings: int):
    """Per-episode keys that depend on (seed, start) only, so every setting of one start
    begins from the same initial logic state (issue 4, controller interface)."""
    per_start = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(seed), i))(jnp.arange(n_starts))
    return jnp.tile(per_start, (n_settings, 1))


@dataclass
class Evaluation:
    """One controller on one layout under several settings: summaries and raw per-episode arrays."""

    layout: Layout
    agent: str
    seed: int
    attacks: list[Attack]
    starts: np.ndarray
    raw: dict

    @property
    def n_starts(self) -> int:
        return len(self.starts)

    def setting(self, i: int) -> dict:
        """Arrays of setting i (a slice of the batch)."""
        s = slice(i * self.n_starts, (i + 1) * self.n_starts)
        return jax.tree_util.tree_map(lambda x: x[s], self.raw)

    def counts(self, i: int) -> dict[str, int]:
        outcome = self.setting(i)["outcome"]
        return {name: int(np.sum(outcome == OUTCOME_NAMES.index(name))) for name in COUNTED}

    def to_json(self, episodes: bool = True) -> dict:
        settings = []
        for i, attack in enumerate(self.attacks):
            arr = self.setting(i)
            counts = self.counts(i)
            entry = {"noise": noise_of(attack), "attack": attack.label,
                     "success_rate": (counts["reached"] + counts["settled"]) / self.n_starts, "counts": counts,
                     "mean_time": float(np.mean(arr["time"])), "mean_final_distance": float(np.mean(arr["final_distance"]))}
            extra = [k for k in ("q_switches", "lambda_switches") if k in arr]
            for k in extra:
                entry[f"mean_{k}"] = float(np.mean(arr[k]))
            if episodes:
                entry["episodes"] = [episode_json(arr, j, extra) for j in range(self.n_starts)]
            settings.append(entry)
        return {"layout": self.layout.name, "agent": self.agent, "seed": self.seed, "settings": settings}


def noise_of(attack: Attack):
    if isinstance(attack, SquareWave):
        return [float(attack.eps_p), float(attack.eps_xi)]
    return None


def episode_json(arr: dict, j: int, extra=()) -> dict:
    out = {"outcome": OUTCOME_NAMES[int(arr["outcome"][j])],
           "start": [round(float(v), 6) for v in arr["start"][j]],
           "final_position": [round(float(v), 6) for v in arr["final_position"][j]],
           "final_distance": float(arr["final_distance"][j]), "time": float(arr["time"][j]),
           "path_length": float(arr["path_length"][j]), "min_clearance": float(arr["min_clearance"][j]),
           "u_r_sign_changes": int(arr["u_r_sign_changes"][j])}
    for k in extra:
        out[k] = int(arr[k][j])
    return out


def evaluate(controller, layout: Layout, attacks: list[Attack], starts, *, seed: int = 0, agent: str = "",
             setpoint=None, cfg: SimConfig = SimConfig()) -> Evaluation:
    """Every start under every attack, in one batch (settings x starts episodes)."""
    setpoint = np.asarray(layout.setpoint if setpoint is None else setpoint, np.float32)
    starts = np.asarray(starts, np.float32)
    n_s, n_a = len(starts), len(attacks)
    batched_attack = jax.tree_util.tree_map(lambda x: jnp.repeat(x, n_s, axis=0), stack(list(attacks)))
    raw = _simulate_jit(controller, layout, jnp.asarray(setpoint), jnp.tile(jnp.asarray(starts), (n_a, 1)),
                        batched_attack, episode_keys(seed, n_s, n_a), cfg)
    raw = jax.tree_util.tree_map(np.asarray, raw)
    return Evaluation(layout=layout, agent=agent, seed=seed, attacks=list(attacks), starts=starts, raw=raw)


def outcome_table(ev: Evaluation) -> str:
    """A Markdown table of outcomes per setting."""
    head = "| setting | " + " | ".join(COUNTED) + " | success |\n|---|" + "---|" * (len(COUNTED) + 1)
    rows = []
    for i, a in enumerate(ev.attacks):
        c = ev.counts(i)
        rows.append(f"| {a.label} | " + " | ".join(str(c[k]) for k in COUNTED)
                    + f" | {(c['reached'] + c['settled']) / ev.n_starts:.2f} |")
    return "\n".join([head] + rows)


def plot_evaluations(evaluations: list[Evaluation], out: str | Path, titles: list[str] | None = None,
                     ncols: int | None = None) -> Path:
    """Trajectory panels in the style of Figs. 3 and 6: one panel per (evaluation, setting);
    obstacles grey, trajectories in alternating colours, x at starts, o at ends, star at p*."""
    from ..plots import _pyplot, draw_obstacles, save_figure

    plt = _pyplot()
    panels = [(ev, i) for ev in evaluations for i in range(len(ev.attacks))]
    ncols = ncols or len(evaluations[0].attacks)
    nrows = int(np.ceil(len(panels) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.6 * ncols, 3.6 * nrows), squeeze=False)
    colours = ["tab:blue", "tab:orange"]
    for n, (ev, i) in enumerate(panels):
        ax = axes[n // ncols][n % ncols]
        arr = ev.setting(i)
        if "trajectory" not in arr:
            raise ValueError("plotting needs trajectories: evaluate with SimConfig(record_trajectory=True)")
        draw_obstacles(ax, ev.layout, ev.layout.setpoint)
        for j in range(ev.n_starts):
            traj = arr["trajectory"][j]
            # positions after the episode ended repeat the end point; drawing them is harmless
            ax.plot(traj[:, 0], traj[:, 1], color=colours[j % 2], lw=0.7, zorder=3)
            ax.plot(*traj[0], "x", color="k", ms=3, zorder=4)
            ax.plot(*arr["final_position"][j], "o", mfc="none", color="k", ms=3, zorder=4)
        c = ev.counts(i)
        label = titles[n] if titles else f"{ev.agent}, {ev.layout.name}"
        ax.set_title(f"{label}\n{ev.attacks[i].label}: reached {c['reached']}, settled {c['settled']}, "
                     f"stuck {c['stuck']}, coll. {c['collision']}", fontsize=7)
        ax.set(xlim=(-8, 8), ylim=(-8, 8), aspect="equal")
        ax.tick_params(labelsize=6)
    for n in range(len(panels), nrows * ncols):
        axes[n // ncols][n % ncols].axis("off")
    return save_figure(fig, out)
