"""Training pi_0 and pi_1 (Sec. 4.4; docs/METHOD.md §12): the canonical task restricted to M^ext_q.

Z \\ M^ext_q joins the collision set: in the barrier of eq. 5 the clearance d becomes
min(distance to the obstacle boundary, distance to the boundary of M^ext_q) inside the set
and 0 outside it. Episodes start inside M^ext_q within 2 w_bev of the obstacle (and satisfy
the other start conditions of docs/METHOD.md §4.2); heading towards p* plus U(-pi/2, pi/2). Training
starts from the normal agent's parameters (footnote 8).

`set_barrier="outside"` is the authors' released training reward instead (docs/METHOD.md §12.1,
a deviation from Sec. 4.4's text): no barrier from the set inside it (d = the obstacle
clearance), and outside it d = min(obstacle clearance, distance to the set clipped to
[1/32, 1]) plus a flat cost of 1 per second.

The set's distance grid is baked into the compiled step as a constant (one 1201 x 1201
float32 array, 5.8 MB).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import env as E
from .. import layouts
from ..config import PAPER, EnvConfig
from ..learning.ppo import Task
from .sets import Sets


def set_clearance(sets: Sets, q: int, position, layout, t=0.0):
    """d for the barrier of the set-restricted reward: min(obstacle clearance, distance to the
    boundary of M^ext_q) inside M^ext_q, 0 outside (Sec. 4.4)."""
    to_set = sets.distance_to_boundary(q, position)
    return jnp.where(to_set > 0, jnp.minimum(E.boundary_distance(layout, position, t), to_set), 0.0)


SET_BARRIERS = ("inside", "outside")
"""`inside`: Sec. 4.4's barrier on the set's boundary from inside; `outside`: the authors' release."""


def outside_clearance(sets: Sets, q: int, position, layout, outside_grid, t=0.0):
    """d for the authors' reward (module docstring): the obstacle clearance inside M^ext_q;
    outside, min(obstacle clearance, distance to M^ext_q clipped to [1/32, 1])."""
    obstacle = E.boundary_distance(layout, position, t)
    to_set = jnp.clip(sets._lookup(outside_grid, sets.distance_extent, position), 1.0 / 32, 1.0)
    inside = sets.distance_to_boundary(q, position) > 0
    return jnp.where(inside, obstacle, jnp.minimum(obstacle, to_set)), inside


def set_task(sets: Sets, q: int, env: EnvConfig = PAPER, layout: str = "canonical",
             critical_start_fraction: float = 0.0, set_barrier: str = "inside") -> Task:
    """The PPO task of pi_q in the canonical setting.

    Starts: uniform on M^ext_q within 2 w_bev of the obstacle (docs/METHOD.md §12). With
    `critical_start_fraction` f > 0, a fraction f of the starts is drawn instead uniformly from
    the disc of radius rho around a random critical point (inside M^sigma, hence in the
    overlap, on both sides of the centre line), the same support but more weight on the
    region where pi_q must commit to one side. f = 0 is the authors' distribution (docs/METHOD.md §12).
    """
    if not 0.0 <= critical_start_fraction <= 1.0:
        raise ValueError(f"critical_start_fraction must be in [0, 1], got {critical_start_fraction}")
    if set_barrier not in SET_BARRIERS:
        raise ValueError(f"set_barrier must be one of {SET_BARRIERS}, got {set_barrier!r}")
    outside_grid = None
    if set_barrier == "outside":
        import numpy as np

        from .sets import outside_distances

        outside_grid = jnp.asarray(outside_distances(np.asarray(sets.labels), sets.partition,
                                                     sets.distance_extent)[q])
    params = E.EnvParams.of(layouts.load(layout))
    reach = 2 * env.w_bev
    critical = jnp.asarray(sets.critical_points, jnp.float32)
    obstacle = params.layout.centres_at(0.0)[0]

    def accept(cand):
        near = jnp.linalg.norm(cand - obstacle, axis=-1) < reach  # for the critical-point discs
        return E.valid_start(cand, params, env) & (sets.distance_to_boundary(q, cand) > 0) & near

    def initial_state(key):
        k_pos, k_head = jax.random.split(key)
        position = E.sample_annulus(k_pos, obstacle, 0.0, reach, accept, 4 * env.start_candidates)
        if critical_start_fraction > 0:
            k_mix, k_pick, k_crit = jax.random.split(jax.random.fold_in(key, 1), 3)
            centre = critical[jax.random.randint(k_pick, (), 0, critical.shape[0])]
            near_critical = E.sample_annulus(k_crit, centre, 0.0, sets.partition.rho, accept, 4 * env.start_candidates)
            position = jnp.where(jax.random.uniform(k_mix) < critical_start_fraction, near_critical, position)
        heading = E.heading_towards(k_head, params.setpoint, position, env.start_heading_spread)
        return E.EnvState(position=position, heading=E.wrap_angle(heading), step=jnp.int32(0))

    def transition(state, action):
        nxt, _, terminated, truncated, info = E.transition(state, action, params, env)
        errors = E.error_vector(params.setpoint, nxt.position, nxt.heading)
        t = nxt.step * env.dt
        if set_barrier == "inside":
            clearance = set_clearance(sets, q, nxt.position, params.layout, t)
            reward, left = E.reward_terms(errors, clearance, env), clearance <= 0
        else:
            clearance, inside = outside_clearance(sets, q, nxt.position, params.layout, outside_grid, t)
            reward, left = E.reward_terms(errors, clearance, env) - env.dt * (~inside), ~inside
        return nxt, reward, terminated, truncated, {**info, "collision": info["collision"] | left}

    return Task(params=params, env=env, initial_state=initial_state, transition=transition)
