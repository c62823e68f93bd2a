"""Reward of eq. 5 with its barrier function, per step (every term times dt, docs/METHOD.md §3)."""

from __future__ import annotations

import jax.numpy as jnp

from ..config import PAPER, EnvConfig
from ..layouts import Layout
from .observation import error_vector


def boundary_distance(layout: Layout, position, t=0.0):
    """|p|_C: distance from p to the nearest obstacle boundary (negative inside an obstacle)."""
    position = jnp.asarray(position, jnp.float32)
    centres = layout.centres_at(t)
    gap = jnp.linalg.norm(centres - position[..., None, :], axis=-1) - jnp.asarray(layout.radii, jnp.float32)
    return jnp.min(gap, axis=-1)


def barrier(chi, config: EnvConfig = PAPER):
    """B(chi) = (chi - w/2)^2 ln(w / (2 chi)) for chi < w/2, else 0 (Sec. 3.1, R3).

    chi is clamped to >= `barrier_clamp` first (inside an obstacle the barrier saturates).
    """
    half = config.half_width
    chi = jnp.maximum(jnp.asarray(chi, jnp.float32), config.barrier_clamp)
    value = (chi - half) ** 2 * jnp.log(half / chi)
    return jnp.where(chi < half, value, 0.0)


def reward_terms(errors, clearance, config: EnvConfig = PAPER):
    """Eq. 5 times dt from [e_p, e_theta] and the clearance d fed to the barrier."""
    e_p, e_theta = errors[..., 0], errors[..., 1]
    cost = (config.c1 * e_p + config.c2 * jnp.abs(e_theta) * jnp.minimum(e_p, config.c3)
            + config.c4 * barrier(clearance, config))
    return -config.dt * cost


def reward(layout: Layout, setpoint, position, heading, t=0.0, config: EnvConfig = PAPER):
    """Per-step reward of eq. 5 on the true state: -dt (c1 e_p + c2 |e_theta| min(e_p, c3) + c4 B(d))."""
    return reward_terms(error_vector(setpoint, position, heading), boundary_distance(layout, position, t), config)
