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


def image_terms(layout: Layout, position, heading, t=0.0, config: EnvConfig = PAPER):
    """Per visible obstacle k: `row_room[k] = r_k^2 - (y_i - dy_k)^2` and `col_sq[k] = (x_j - dx_k)^2`.

    A pixel (i, j) is inside obstacle k when `col_sq[k][j] < row_room[k][i]` (strict), so the
    per-pixel test of Sec. 3.1's image separates into a row term and a column term.
    Shapes (k, ..., n_res): 2 k n_res floats describe a whole image.
    """
    dx, dy, radii = obstacles_in_body_frame(layout, position, heading, t)
    grid = jnp.asarray(config.pixel_coordinates, jnp.float32)
    dx, dy, radii = (jnp.moveaxis(a, -1, 0)[..., None] for a in (dx, dy, radii))
    return radii**2 - (grid - dy) ** 2, (grid - dx) ** 2


def render_image(layout: Layout, position, heading, t=0.0, config: EnvConfig = PAPER):
    """The binary image of Sec. 3.1, shape (..., n_res, n_res), uint8 0/1.

    Pixel (i, j) shows the world point p' + Rot(theta') (x_j, y_i), x = y = (w_bev/2)
    linspace(-1, 1, n_res): rows are body y (row 0 = right, last row = left), columns body x
    (column 0 = behind, last column = ahead). A pixel is 1 when its point lies strictly inside
    an obstacle; only the `max_visible` nearest obstacles can be, and only they are tested.
    """
    row_room, col_sq = image_terms(layout, position, heading, t, config)
    inside = col_sq[..., None, :] < row_room[..., :, None]  # (k, ..., rows, cols)
    return jnp.any(inside, axis=0).astype(jnp.uint8) if inside.shape[0] > 1 else inside[0].astype(jnp.uint8)


def render_image_batch_last(layout: Layout, position, heading, t=0.0, config: EnvConfig = PAPER):
    """The same images for a batch (B,) of poses, laid out (n_res, n_res, B) as float32 0/1.

    The network's convolution runs along a contiguous batch axis (learning.networks); rendering
    straight into that layout avoids a transpose that XLA may turn into a strided layout.
    """
    return image_from_terms_batch_last(*image_terms(layout, position, heading, t, config))


def image_from_terms_batch_last(row_room, col_sq):
    """Images (n_res, n_res, B) float32 0/1 from `image_terms` of a batch, shapes (k, B, n_res).

    Where many images are rendered at once, materialise the terms first (e.g. compute them
    outside a loop): fused into this per-pixel compare, XLA recomputes the trigonometry of
    `image_terms` for every pixel, which made PPO's per-epoch rendering ~5x slower.
    """
    inside = jnp.moveaxis(col_sq, -1, -2)[:, None, :, :] < jnp.moveaxis(row_room, -1, -2)[:, :, None, :]
    return jnp.any(inside, axis=0).astype(jnp.float32)


def observe(layout: Layout, setpoint, position, heading, t=0.0, config: EnvConfig = PAPER):
    """(vector, image) for a perceived pose: vector [e_p, e_theta] float32, image uint8 (64, 64)."""
    return error_vector(setpoint, position, heading), render_image(layout, position, heading, t, config)


def in_memory(tree, flag):
    """`tree` written to memory before its consumers run: a `lax.cond` on a traced `flag >= 0` that
    always takes its first branch, which XLA cannot fuse across (`lax.optimization_barrier` is
    dropped before fusion on CPU). With a constant flag it is a no-op."""
    return jax.lax.cond(jnp.asarray(flag) >= 0, lambda x: x, lambda x: jax.tree_util.tree_map(jnp.zeros_like, x),
                        tree)


def render_image_batch_last_in_scan(layout: Layout, position, heading, t, config: EnvConfig = PAPER):
    """`render_image_batch_last` for use inside `lax.scan` (the simulator, the game of App. C.3):
    the per-obstacle row / column terms are computed once and stored pixel-major before the
    per-pixel compare. Fused into it, XLA recomputed their trigonometry and top-k gathers for every
    pixel and read them across the batch axis (about 12x slower on a 2-core CPU). Same images."""
    terms = tuple(jnp.swapaxes(a, -1, -2) for a in image_terms(layout, position, heading, t, config))
    row_room, col_sq = in_memory(terms, t)
    return image_from_terms_batch_last(jnp.swapaxes(row_room, -1, -2), jnp.swapaxes(col_sq, -1, -2))
