"""`evaluate`: many starts x many attack settings of one controller on one layout, one jitted call.

Returns an `Evaluation`: the raw per-episode record (`simulate.Episodes`) and its summaries,
the JSON document of `multihyrl evaluate` (docs/CLI.md).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .. import report
from ..layouts import Layout, SetpointSchedule, as_schedule
from ..layouts.layout import unnamed
from ..types import Attack, Controller
from .noise import SquareWave, stack
from .simulate import Episodes, SimConfig, simulate


@partial(jax.jit, static_argnames=("cfg",))
def simulate_batch(controller, layout, setpoint, starts, attack, keys, cfg):
    """`simulate`, jitted (one compile per controller, layout and attack type, shape and `cfg`)."""
    return simulate(controller, layout, setpoint, starts, attack, keys, cfg)


def episode_keys(seed: int, n_starts: int, n_settings: int):
    """Per-episode keys that depend on (seed, start) only, so every setting of one start
    begins from the same initial logic state."""
    per_start = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(seed), i))(jnp.arange(n_starts))
    return jnp.tile(per_start, (n_settings, 1))


@dataclass
class Evaluation:
    """One controller on one layout under several settings: summaries and raw per-episode arrays
    (settings x starts episodes, setting-major)."""

    layout: Layout
    agent: str
    seed: int
    attacks: list[Attack]
    starts: np.ndarray  # (S, 3)
    raw: Episodes  # NumPy arrays, leading axis len(attacks) * S

    @property
    def n_starts(self) -> int:
        return len(self.starts)

    def setting(self, i: int) -> Episodes:
        """The episodes of setting i (a slice of the batch)."""
        s = slice(i * self.n_starts, (i + 1) * self.n_starts)
        return jax.tree_util.tree_map(lambda x: x[s], self.raw)

    def only_start(self, j: int) -> "Evaluation":
        """This evaluation restricted to start j (every setting): the same numbers, bit for bit, as
        the batch computed them (an episode simulated alone can differ in the last float bits)."""
        rows = np.arange(len(self.attacks)) * self.n_starts + j
        return dataclasses.replace(self, starts=self.starts[j:j + 1], raw=jax.tree_util.tree_map(lambda x: x[rows],
                                                                                                  self.raw))

    def counts(self, i: int) -> dict[str, int]:
        """Episodes of setting i per outcome label."""
        return report.outcome_counts(self.setting(i).outcome)

    def to_json(self, episodes: bool = True) -> dict:
        settings = []
        for i, attack in enumerate(self.attacks):
            arr = self.setting(i)
            counts = self.counts(i)
            entry = {"noise": noise_of(attack), "attack": attack.label, "success_rate": report.success_rate(counts),
                     "counts": counts, "mean_time": float(np.mean(arr.time)),
                     "mean_final_distance": float(np.mean(arr.final_distance))}
            extra = switch_counts(arr)
            for k in extra:
                entry[f"mean_{k}"] = float(np.mean(arr.stats[k]))
            if episodes:
                entry["episodes"] = [episode_json(arr, j, extra) for j in range(self.n_starts)]
            settings.append(entry)
        return {"layout": self.layout.name, "agent": self.agent, "seed": self.seed, "settings": settings}


SWITCH_COUNTS = ("q_switches", "lambda_switches")
"""The hybrid supervisor's per-episode switch counters, reported where a controller has them."""


def switch_counts(arr: Episodes) -> list[str]:
    return [k for k in SWITCH_COUNTS if k in arr.stats]


def noise_of(attack: Attack):
    if isinstance(attack, SquareWave):
        return [float(attack.eps_p), float(attack.eps_xi)]
    return None


def episode_json(arr: Episodes, j: int, extra=()) -> dict:
    out = {"outcome": report.outcome_label(arr.outcome[j]),
           "start": [round(float(v), 6) for v in arr.start[j]],
           "final_position": [round(float(v), 6) for v in arr.final_position[j]],
           "final_distance": float(arr.final_distance[j]), "time": float(arr.time[j]),
           "path_length": float(arr.path_length[j]), "min_clearance": float(arr.min_clearance[j]),
           "u_r_sign_changes": int(arr.u_r_sign_changes[j])}
    for k in extra:
        out[k] = int(arr.stats[k][j])
    return out


def anonymous(obj):
    """`obj` with every `name` field blanked, nested controllers, policies, attacks and layouts
    included, and sets reduced to what a simulation reads (`Sets.for_simulation`). Names label
    results and take no part in the computation, but they are static pytree fields: without this,
    every agent and layout of the same shapes would compile its own simulation."""
    if isinstance(obj, Layout):
        return unnamed(obj)
    if not dataclasses.is_dataclass(obj) or isinstance(obj, type):
        return obj
    if hasattr(obj, "for_simulation"):
        obj = obj.for_simulation()
    changes = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if f.name == "name" and isinstance(value, str):
            changes[f.name] = ""
        elif isinstance(value, Layout) or (dataclasses.is_dataclass(value) and not isinstance(value, type)):
            changes[f.name] = anonymous(value)
    return dataclasses.replace(obj, **changes) if changes else obj


def evaluate(controller: Controller, layout: Layout, attacks: list[Attack], starts, *, seed: int = 0,
             agent: str = "", setpoint=None, cfg: SimConfig = SimConfig()) -> Evaluation:
    """Every start under every attack, in one batch (settings x starts episodes). `setpoint`:
    p* (2,), a `layouts.SetpointSchedule`, or None for the layout's own (its cycle if it has one)."""
    setpoint = layout.schedule() if setpoint is None else as_schedule(
        setpoint if isinstance(setpoint, SetpointSchedule) else np.asarray(setpoint, np.float32))
    starts = np.asarray(starts, np.float32)
    n_s, n_a = len(starts), len(attacks)
    stacked = stack([anonymous(a) for a in attacks])
    if getattr(attacks[0], "per_start", False):  # a sequence per start (`noise.Replay`): (n_a, S, ...) as it is
        shapes = {x.shape[1] for x in jax.tree_util.tree_leaves(stacked)}
        if shapes != {n_s}:
            raise ValueError(f"{attacks[0].label}: its sequences are for {sorted(shapes)} starts, not {n_s}")
        batched_attack = jax.tree_util.tree_map(lambda x: x.reshape((n_a * n_s,) + x.shape[2:]), stacked)
    else:
        batched_attack = jax.tree_util.tree_map(lambda x: jnp.repeat(x, n_s, axis=0), stacked)
    raw = simulate_batch(anonymous(controller), unnamed(layout), setpoint, jnp.tile(jnp.asarray(starts), (n_a, 1)),
                        batched_attack, episode_keys(seed, n_s, n_a), cfg)
    raw = jax.tree_util.tree_map(np.asarray, raw)
    return Evaluation(layout=layout, agent=agent, seed=seed, attacks=list(attacks), starts=starts, raw=raw)


def outcome_table(ev: Evaluation) -> str:
    """A Markdown table of outcomes per setting."""
    rows = []
    for i, a in enumerate(ev.attacks):
        c = ev.counts(i)
        rows.append({"setting": a.label, **c, "success": f"{report.success_rate(c):.2f}"})
    return report.markdown_table(rows)
