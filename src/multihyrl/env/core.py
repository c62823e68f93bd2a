"""The functional bird's-eye-view environment (Sec. 3.1), gymnax style.

State and parameters are small frozen pytrees; `reset` and `step` are pure functions that
`jax.jit` and `jax.vmap` take as they are; the observation is a function of the state.
The same code serves training (PPO), the critical-point search and batched evaluation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ..config import PAPER, EnvConfig
from ..layouts import Layout
from .dynamics import integrate, wrap_angle
from .observation import error_vector, render_image
from .reward import boundary_distance, reward_terms


class StepEnd(IntEnum):
    """Why a step of the functional environment ended its episode (0 = it did not), as
    `info["outcome"]`. Whole evaluation episodes are classified by `types.EpisodeOutcome`,
    which also tells settled from stuck at the horizon."""

    RUNNING = 0
    REACHED = 1
    COLLISION = 2
    OUT_OF_BOUNDS = 3
    HORIZON = 4


class Observation(NamedTuple):
    """vector [e_p, e_theta] float32 (..., 2) and image uint8 (..., n_res, n_res)."""

    vector: Any
    image: Any


@dataclass(frozen=True)
class EnvParams:
    """What varies between episodes without recompiling: the layout and the set point p*."""

    layout: Layout
    setpoint: Any  # (2,) float32: p*

    @classmethod
    def of(cls, layout: Layout, setpoint=None) -> "EnvParams":
        return cls(layout=layout, setpoint=jnp.asarray(layout.setpoint if setpoint is None else setpoint, jnp.float32))


@dataclass(frozen=True)
class EnvState:
    """True vehicle state z = (p, theta) and the step counter (time = step * dt)."""

    position: Any  # (..., 2) float32: p
    heading: Any  # (...,) float32: theta, wrapped to [-pi, pi)
    step: Any  # (...,) int32: samples since the episode began (time = step * dt)


jax.tree_util.register_dataclass(EnvParams, data_fields=["layout", "setpoint"], meta_fields=[])
jax.tree_util.register_dataclass(EnvState, data_fields=["position", "heading", "step"], meta_fields=[])


def get_obs(state: EnvState, params: EnvParams, config: EnvConfig = PAPER) -> Observation:
    """The noiseless observation of a state (Sec. 3.1)."""
    t = state.step * config.dt
    return Observation(error_vector(params.setpoint, state.position, state.heading),
                       render_image(params.layout, state.position, state.heading, t, config))


def valid_start(position, params: EnvParams, config: EnvConfig = PAPER):
    """The acceptance test of the training start distribution (docs/METHOD.md §4.2)."""
    gap = jnp.linalg.norm(params.layout.centres_at(0.0) - position[..., None, :], axis=-1)
    far_from_obstacles = jnp.all(gap > config.start_obstacle_factor * jnp.asarray(params.layout.radii), axis=-1)
    to_goal = jnp.linalg.norm(position - params.setpoint, axis=-1)
    return far_from_obstacles & (to_goal > config.start_setpoint_min_factor * config.obstacle_radius) & (
        to_goal < config.start_setpoint_max)


def sample_start(key, params: EnvParams, config: EnvConfig = PAPER):
    """The training start distribution (docs/METHOD.md §4.2): (position, heading).

    The authors drew it as p ~ U([-9, 9]^2) rejected until 2 r < |p - p*| < 6 and
    |p - p_ob,i| > 1.1 r_i. The accepted set is the annulus 2 r < |p - p*| < 6 minus the box's
    outside and the obstacle discs, so we draw uniformly on the annulus (area-uniform radius)
    and reject only the box and the obstacles: the same distribution, with a ~95% acceptance
    rate instead of ~33%. Rounds of `start_candidates` draws repeat (lax.while_loop) until
    one is valid. Heading: towards p* plus U(-pi/2, pi/2).
    """
    key_heading, key_pos = jax.random.split(key)
    r_min = config.start_setpoint_min_factor * config.obstacle_radius

    def accept(cand):
        return valid_start(cand, params, config) & jnp.all(jnp.abs(cand) < config.start_box, axis=-1)

    position = sample_annulus(key_pos, params.setpoint, r_min, config.start_setpoint_max, accept,
                              config.start_candidates)
    return position, heading_towards(key_heading, params.setpoint, position, config.start_heading_spread)


def sample_annulus(key, centre, r_min: float, r_max: float, accept: Callable, candidates: int):
    """A point uniform on {r_min < |p - centre| < r_max} restricted to `accept(p)`: exact
    rejection sampling in rounds of `candidates` area-uniform draws (lax.while_loop) until a
    round holds an accepted one; the first accepted is returned."""

    def draw(k):
        u = jax.random.uniform(k, (candidates, 2))
        radius = jnp.sqrt(r_min**2 + u[:, 0] * (r_max**2 - r_min**2))
        angle = 2 * jnp.pi * u[:, 1]
        cand = centre + radius[:, None] * jnp.stack([jnp.cos(angle), jnp.sin(angle)], axis=-1)
        ok = accept(cand)
        return cand[jnp.argmax(ok)], jnp.any(ok)

    def round_(carry):
        k, _, _ = carry
        k, sub = jax.random.split(k)
        return (k, *draw(sub))

    _, position, _ = jax.lax.while_loop(lambda c: ~c[2], round_, round_((key, jnp.zeros(2), False)))
    return position


def heading_towards(key, setpoint, position, spread: float):
    """The heading pointing from `position` at p*, plus U(-spread, spread)."""
    towards = jnp.arctan2(*(setpoint - position)[::-1])
    return towards + jax.random.uniform(key, (), minval=-spread, maxval=spread)


def initial_state(key, params: EnvParams, config: EnvConfig = PAPER) -> EnvState:
    """A state drawn from the training start distribution, at step 0."""
    position, heading = sample_start(key, params, config)
    return EnvState(position=position, heading=wrap_angle(heading), step=jnp.int32(0))


def reset(key, params: EnvParams, config: EnvConfig = PAPER) -> tuple[EnvState, Observation]:
    """A fresh episode from the training start distribution: (state, observation)."""
    state = initial_state(key, params, config)
    return state, get_obs(state, params, config)


def transition(state: EnvState, action, params: EnvParams, config: EnvConfig = PAPER):
    """One step without an observation: (next state, reward, terminated, truncated, outcome).

    Integrates eq. 4 exactly over dt, scores eq. 5 on the true next state, and classifies:
    reached (|p - p*| <= 0.1), collision, out of bounds, horizon. Whether collision and
    leaving the world terminate is the config's mode (training: they do not).
    """
    position, heading = integrate(state.position, state.heading, action, config.dt, config.min_turn_speed)
    step = state.step + 1
    t = step * config.dt
    clearance = boundary_distance(params.layout, position, t)
    errors = error_vector(params.setpoint, position, heading)
    rew = reward_terms(errors, clearance, config)
    reached = errors[..., 0] <= config.setpoint_radius
    collision = clearance <= 0
    out = jnp.any(jnp.abs(position) > config.world_bound, axis=-1)
    horizon = step >= config.horizon
    terminated = reached | (collision & config.terminate_on_collision) | (out & config.terminate_on_out_of_bounds)
    truncated = horizon & ~terminated
    outcome = jnp.select(
        [reached, collision & config.terminate_on_collision, out & config.terminate_on_out_of_bounds, horizon],
        [StepEnd.REACHED, StepEnd.COLLISION, StepEnd.OUT_OF_BOUNDS, StepEnd.HORIZON], StepEnd.RUNNING)
    info = {"outcome": outcome.astype(jnp.int32), "collision": collision, "out_of_bounds": out, "reached": reached}
    return EnvState(position, heading, step), rew, terminated, truncated, info


def step(state: EnvState, action, params: EnvParams, config: EnvConfig = PAPER):
    """Pure step: (next state, observation, reward, terminated, truncated, info). No reset."""
    nxt, rew, terminated, truncated, info = transition(state, action, params, config)
    return nxt, get_obs(nxt, params, config), rew, terminated, truncated, info


def step_autoreset(key, state: EnvState, action, params: EnvParams, config: EnvConfig = PAPER):
    """`step` for one env, then a fresh episode where the old one ended.

    The observation is that of the state returned (the new episode's first one after a
    reset), computed once. For a batch prefer `batch_step_autoreset`.
    """
    nxt, rew, terminated, truncated, info = transition(state, action, params, config)
    done = terminated | truncated
    nxt = select_where(done, initial_state(key, params, config), nxt)
    return nxt, get_obs(nxt, params, config), rew, done, {**info, "terminated": terminated, "truncated": truncated}


def batch_step_autoreset(keys, state: EnvState, action, params: EnvParams, config: EnvConfig = PAPER):
    """`step_autoreset` over a leading batch axis, drawing fresh starts only when needed.

    Identical results to `jax.vmap(step_autoreset)` with the same keys; the start sampler
    runs (for the whole batch) only on steps where some episode ended.
    """
    nxt, rew, terminated, truncated, info = jax.vmap(transition, in_axes=(0, 0, None, None))(
        state, action, params, config)
    done = terminated | truncated
    nxt = reset_where_done(done, lambda: jax.vmap(initial_state, in_axes=(0, None, None))(keys, params, config), nxt)
    obs = jax.vmap(get_obs, in_axes=(0, None, None))(nxt, params, config)
    return nxt, obs, rew, done, {**info, "terminated": terminated, "truncated": truncated}


def reset_where_done(done, fresh_states: Callable[[], EnvState], state: EnvState) -> EnvState:
    """Batched auto-reset: finished episodes take a fresh state from `fresh_states()`.

    `fresh_states` is only evaluated (under `lax.cond`) when some episode in the batch ended.
    """
    return jax.lax.cond(jnp.any(done), lambda: select_where(done, fresh_states(), state), lambda: state)


def select_where(mask, new: EnvState, old: EnvState) -> EnvState:
    """Per batch element, `new` where mask else `old`."""
    return jax.tree_util.tree_map(lambda a, b: jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - mask.ndim)), a, b),
                                  new, old)
