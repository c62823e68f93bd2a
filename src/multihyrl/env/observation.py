"""Observations of Sec. 3.1: [e_p, e_theta] and the rotated bird's-eye-view image.

Both are computed from the *perceived* state z' = z + m (position p', heading theta').
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..config import PAPER, EnvConfig
from ..layouts import Layout
from .dynamics import wrap_angle


def error_vector(setpoint, position, heading):
    """[e_p, e_theta] (Sec. 3.1): distance to p* and heading error wrapped to [-pi, pi)."""
    position = jnp.asarray(position, jnp.float32)
    delta = jnp.asarray(setpoint, jnp.float32) - position
    e_p = jnp.linalg.norm(delta, axis=-1)
    e_theta = wrap_angle(jnp.arctan2(delta[..., 1], delta[..., 0]) - jnp.asarray(heading, jnp.float32))
    return jnp.stack([e_p, e_theta], axis=-1).astype(jnp.float32)


def obstacles_in_body_frame(layout: Layout, position, heading, t=0.0):
    """Centres (dx, dy) of the `max_visible` nearest obstacles in the body frame, and their radii.

    Body frame: x forward along xi, y to the left. Only obstacles that can appear in the image
    matter; `Layout.max_visible` bounds how many can at once, so the nearest ones suffice.
    Returns three arrays of shape (..., k).
    """
    position = jnp.asarray(position, jnp.float32)
    heading = jnp.asarray(heading, jnp.float32)
    centres = layout.centres_at(t)
    radii = jnp.asarray(layout.radii, jnp.float32)
    rel = centres - position[..., None, :]
    n = radii.shape[0]
    k = layout.max_visible or n
    if k < n:
        gap = jnp.linalg.norm(rel, axis=-1) - radii
        _, idx = jax.lax.top_k(-gap, k)
        rel = jnp.take_along_axis(rel, idx[..., None], axis=-2)
        radii = radii[idx]
    else:
        radii = jnp.broadcast_to(radii, rel.shape[:-1])
    cos, sin = jnp.cos(heading)[..., None], jnp.sin(heading)[..., None]
    dx = cos * rel[..., 0] + sin * rel[..., 1]
    dy = -sin * rel[..., 0] + cos * rel[..., 1]
    return dx, dy, radii


def render_image(layout: Layout, position, heading, t=0.0, config: EnvConfig = PAPER):
    """The binary image of Sec. 3.1, shape (..., n_res, n_res), uint8 0/1.

    Pixel (i, j) shows the world point p' + Rot(theta') (x_j, y_i), x = y = (w_bev/2)
    linspace(-1, 1, n_res): rows are body y (row 0 = right, last row = left), columns body x
    (column 0 = behind, last column = ahead). A pixel is 1 when its point lies strictly inside
    an obstacle. Per obstacle the test (x_j - dx)^2 < r^2 - (y_i - dy)^2 separates into a
    row term and a column term, so a pixel costs one compare.
    """
    dx, dy, radii = obstacles_in_body_frame(layout, position, heading, t)
    grid = jnp.asarray(config.pixel_coordinates, jnp.float32)
    image = None
    for k in range(dx.shape[-1]):
        row_room = radii[..., k, None] ** 2 - (grid - dy[..., k, None]) ** 2  # (..., rows)
        col_sq = (grid - dx[..., k, None]) ** 2  # (..., cols)
        inside = col_sq[..., None, :] < row_room[..., :, None]
        image = inside if image is None else image | inside
    return image.astype(jnp.uint8)


def observe(layout: Layout, setpoint, position, heading, t=0.0, config: EnvConfig = PAPER):
    """(vector, image) for a perceived pose: vector [e_p, e_theta] float32, image uint8 (64, 64)."""
    return error_vector(setpoint, position, heading), render_image(layout, position, heading, t, config)
