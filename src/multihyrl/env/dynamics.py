"""Vehicle dynamics (eq. 4) and their exact zero-order-hold solution."""

from __future__ import annotations

import jax.numpy as jnp


def wrap_angle(angle):
    """Map an angle to [-pi, pi)."""
    return jnp.mod(angle + jnp.pi, 2 * jnp.pi) - jnp.pi


def integrate(position, heading, action, dt, min_turn_speed: float = 0.0):
    """Exact solution of eq. 4 over a hold of length dt with the input held constant.

    p' = u_v xi, xi' = u_r Rot(-pi/2) xi, i.e. theta' = -u_r (positive u_r turns clockwise).
    With omega = -u_r the vehicle moves on a circular arc; its chord has length
    u_v dt sinc(omega dt / 2) and points along theta + omega dt / 2, which is a straight line
    of length u_v dt when u_r = 0 (the sinc form has no special case and no division by 0).
    The action is clipped to [-1, 1]^2. Batches over leading axes; returns (position, heading)
    with the heading wrapped to [-pi, pi).

    `min_turn_speed` > 0 freezes the heading while |u_v| <= min_turn_speed (the authors'
    training environment turns only while the vehicle moves; docs/METHOD.md §12.2). The default 0
    is eq. 4 exactly.
    """
    position = jnp.asarray(position, jnp.float32)
    heading = jnp.asarray(heading, jnp.float32)
    action = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
    u_v, u_r = action[..., 0], action[..., 1]
    turn = -u_r * dt
    if min_turn_speed > 0:
        turn = jnp.where(jnp.abs(u_v) > min_turn_speed, turn, 0.0)
    half = 0.5 * turn
    chord = u_v * dt * jnp.sinc(half / jnp.pi)  # jnp.sinc(x) = sin(pi x) / (pi x)
    mid = heading + half
    step = jnp.stack([chord * jnp.cos(mid), chord * jnp.sin(mid)], axis=-1)
    return position + step, wrap_angle(heading + turn)
