"""Batched sample-and-hold closed-loop simulation (App. B.4, eqs. 31-40; DESIGN.md §7).

At every sample t_k = k dt the attack perturbs the measured state, the controller maps the
perceived observation to an input (and updates its logic), and the input is held over
[t_k, t_k + dt] with the exact integrator of eq. 4. Events inside a hold are found as in
continuous time: the hold is cut into `substeps` chords of the arc (5 ms by default, chord
error < 4e-6) and each chord is tested exactly against the obstacles, the 0.1-ball around p*
and the world's box; the episode ends at the first crossing along the chord.

Outcomes (kept apart): reached (entered the 0.1-ball), collision, out_of_bounds, and at the
horizon settled (within `settle_radius` = w_bev / 2 of p*) or stuck (farther).
success = reached + settled.

Everything is written for an explicit leading batch axis (episodes = starts x settings), so
one jitted call simulates a whole experiment.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ..config import EVAL, EnvConfig
from ..env import error_vector, integrate, render_image_batch_last
from ..layouts import Layout


class EpisodeOutcome(IntEnum):
    RUNNING = 0
    REACHED = 1
    SETTLED = 2
    STUCK = 3
    COLLISION = 4
    OUT_OF_BOUNDS = 5


OUTCOME_NAMES = ("running", "reached", "settled", "stuck", "collision", "out_of_bounds")
COUNTED = OUTCOME_NAMES[1:]


@dataclass(frozen=True)
class SimConfig:
    """Sample-and-hold settings (DESIGN.md §7)."""

    horizon: int = 200  # samples: 10 s at dt = 0.05
    substeps: int = 10  # chords per hold: 5 ms
    settle_radius: float = 1.0  # w_bev / 2
    record_trajectory: bool = False
    env: EnvConfig = field(default_factory=lambda: EVAL)


class Perceived(NamedTuple):
    """What a controller sees at a sample, for a batch of B episodes: vector [e_p, e_theta]
    (B, 2) and the image laid out batch-last, (n_res, n_res, B) float32 0/1 (the layout the
    network's convolution runs fastest on; `jnp.moveaxis(image_t, -1, 0)` gives (B, H, W))."""

    vector: Any
    image_t: Any


def perceive(layout: Layout, setpoint, position, heading, t, env: EnvConfig) -> Perceived:
    """The observation of Sec. 3.1 at perceived poses, batch-last."""
    return Perceived(error_vector(setpoint, position, heading),
                     render_image_batch_last(layout, position, heading, t, env))


def _first_entry(a, d, centre, radius):
    """Smallest s in [0, 1] with |a + s d - centre| <= radius (inf if none), and the chord's
    closest distance to centre. Batched over leading axes; a, d, centre (..., 2)."""
    rel = a - centre
    dd = jnp.maximum(jnp.sum(d * d, axis=-1), 1e-20)
    b = jnp.sum(rel * d, axis=-1)
    c = jnp.sum(rel * rel, axis=-1) - radius**2
    disc = b * b - dd * c
    s_hit = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / dd
    inside0 = c <= 0
    hit = inside0 | ((disc >= 0) & (s_hit >= 0) & (s_hit <= 1))
    s = jnp.where(inside0, 0.0, jnp.where(hit, s_hit, jnp.inf))
    s_close = jnp.clip(-b / dd, 0.0, 1.0)
    closest = jnp.linalg.norm(rel + s_close[..., None] * d, axis=-1)
    return s, closest


def _box_exit(a, d, bound):
    """Smallest s in [0, 1] at which a + s d leaves [-bound, bound]^2 (inf if it does not)."""
    b = a + d
    out_end = jnp.abs(b) > bound
    # linear crossing per coordinate: |a_i + s d_i| = bound with sign of the end point
    target = jnp.sign(b) * bound
    s = jnp.where(out_end, (target - a) / jnp.where(d == 0, 1.0, d), jnp.inf)
    return jnp.min(jnp.clip(s, 0.0, 1.0) + jnp.where(out_end, 0.0, jnp.inf), axis=-1)


def simulate(controller, layout: Layout, setpoint, starts, attack, keys, cfg: SimConfig = SimConfig()) -> dict:
    """Simulate B episodes: starts (B, 3) = (x, y, theta), a batched attack (leading axis B),
    keys (B, 2) per episode. Returns a dict of per-episode arrays (see `EPISODE_FIELDS`)."""
    env = cfg.env
    setpoint = jnp.asarray(setpoint, jnp.float32)
    starts = jnp.asarray(starts, jnp.float32)
    n = starts.shape[0]
    k_ctrl, k_attack = jax.vmap(lambda k: jax.random.split(k, 2))(keys).transpose(1, 0, 2)
    position, heading = starts[:, :2], starts[:, 2]
    logic = controller.init(k_ctrl, position, heading, layout, setpoint)
    h = env.dt / cfg.substeps
    radii = jnp.asarray(layout.radii, jnp.float32)

    def hold(carry, j, action, t0):
        """One chord of the held arc; ends the episode at the first event on it."""
        pos, head, done, outcome, t_end, length, clearance = carry
        nxt, nhead = integrate(pos, head, action, h)
        d = nxt - pos
        centres = layout.centres_at(t0 + (j + 0.5) * h)  # (N, 2)
        s_obs, close_obs = _first_entry(pos[:, None, :], d[:, None, :], centres, radii)
        s_col = jnp.min(s_obs, axis=-1)
        s_goal, _ = _first_entry(pos, d, setpoint, env.setpoint_radius)
        s_out = _box_exit(pos, d, env.world_bound)
        s_event = jnp.minimum(jnp.minimum(s_col, s_goal), s_out)
        event = jnp.isfinite(s_event) & ~done
        code = jnp.where(s_goal <= jnp.minimum(s_col, s_out), EpisodeOutcome.REACHED,
                         jnp.where(s_col <= s_out, EpisodeOutcome.COLLISION, EpisodeOutcome.OUT_OF_BOUNDS))
        frac = jnp.where(event, s_event, 1.0)
        live = ~done
        end = pos + frac[:, None] * d
        seg_clear = jnp.min(close_obs - radii, axis=-1)
        clearance = jnp.where(live, jnp.minimum(clearance, seg_clear), clearance)
        length = length + jnp.where(live, frac * jnp.linalg.norm(d, axis=-1), 0.0)
        pos = jnp.where(live[:, None], end, pos)
        head = jnp.where(live & ~event, nhead, head)
        t_end = jnp.where(event, t0 + (j + frac) * h, t_end)
        outcome = jnp.where(event, code, outcome)
        return (pos, head, done | event, outcome, t_end, length, clearance), None

    def sample(carry, k):
        state, logic, last_sign, changes = carry
        pos, head, done = state[0], state[1], state[2]
        t = k * env.dt
        dp, dth = jax.vmap(lambda a, key, p, th, lg: a.perturbation(k, jax.random.fold_in(key, k), p, th,
                                                                    controller, lg))(
            attack, k_attack, pos, head, logic)
        p_seen, th_seen = pos + dp, head + dth
        obs = perceive(layout, setpoint, p_seen, th_seen, t, env)
        action, new_logic = controller.act(logic, obs, p_seen, th_seen, t, layout, setpoint)
        action = jnp.clip(action, -1.0, 1.0)
        logic = jax.tree_util.tree_map(lambda a, b: jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), b, a),
                                       new_logic, logic)
        sign = jnp.sign(action[:, 1])
        flip = (sign != 0) & (last_sign != 0) & (sign != last_sign) & ~done
        changes = changes + flip
        last_sign = jnp.where((sign != 0) & ~done, sign, last_sign)
        state, _ = jax.lax.scan(lambda c, j: hold(c, j, action, t), state, jnp.arange(cfg.substeps))
        record = {"position": state[0], "action": action, "perceived": p_seen,
                  "logic": logic} if cfg.record_trajectory else {}
        return (state, logic, last_sign, changes), record

    init_state = (position, heading, jnp.zeros(n, bool), jnp.zeros(n, jnp.int32),
                  jnp.full(n, cfg.horizon * env.dt, jnp.float32), jnp.zeros(n, jnp.float32),
                  jnp.full(n, jnp.inf, jnp.float32))
    init_clear = jnp.min(jnp.linalg.norm(position[:, None] - layout.centres_at(0.0), axis=-1) - radii, axis=-1)
    init_state = init_state[:6] + (init_clear,)
    carry = (init_state, logic, jnp.zeros(n, jnp.float32), jnp.zeros(n, jnp.int32))
    (state, logic, _, changes), trace = jax.lax.scan(sample, carry, jnp.arange(cfg.horizon))
    pos, head, done, outcome, t_end, length, clearance = state
    final_distance = jnp.linalg.norm(pos - setpoint, axis=-1)
    outcome = jnp.where(done, outcome, jnp.where(final_distance <= cfg.settle_radius, EpisodeOutcome.SETTLED,
                                                 EpisodeOutcome.STUCK))
    result = {"outcome": outcome, "time": t_end, "final_position": pos, "final_heading": head,
              "final_distance": final_distance, "path_length": length, "min_clearance": clearance,
              "u_r_sign_changes": changes, "start": starts}
    summary = getattr(controller, "summary", None)  # per-episode statistics a controller reports
    if summary is not None:
        result.update(summary(logic))
    if cfg.record_trajectory:
        result["trajectory"] = jnp.concatenate([position[:, None], jnp.moveaxis(trace["position"], 0, 1)], axis=1)
        result["actions"] = jnp.moveaxis(trace["action"], 0, 1)
        result["perceived"] = jnp.moveaxis(trace["perceived"], 0, 1)
        result["logic_trace"] = jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, 0, 1), trace["logic"])
    return result

