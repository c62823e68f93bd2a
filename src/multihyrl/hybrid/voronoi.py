"""The relaxed Voronoi partition of App. B.3 (docs/METHOD.md §8).

p belongs to cell l if l is its nearest obstacle centre; otherwise it does not if p lies
within sqrt(2) w_bev / 2 of the boundary of its nearest obstacle; otherwise it does if any
of 50 points on the circle of radius 0.75 x (distance to the nearest centre) around p has l
as its nearest centre. Cells overlap, which keeps the supervisor free of Zeno behaviour.

Vectorised exactly, and unrolled over the (static) obstacle count so that everything is one
elementwise kernel over the batch and the circle points: the nearest centre of a circle point
x_k = p + rho u_k minimises |c_m|^2 - 2 x_k . c_m (two fused multiply-adds per pair).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from ..config import PAPER


@dataclass(frozen=True)
class VoronoiConfig:
    """The relaxed Voronoi rule's constants (App. B.3; docs/METHOD.md §8)."""

    margin_factor: float = 0.75  # circle radius / distance to the nearest centre
    circle_points: int = 50
    clearance: float = PAPER.visibility_radius  # sqrt(2) w_bev / 2


def _nearest(scores):
    """Running argmin over a list of equally shaped arrays (first index wins ties, like argmin)."""
    best, idx = scores[0], jnp.zeros(scores[0].shape, jnp.int32)
    for m in range(1, len(scores)):
        better = scores[m] < best
        best, idx = jnp.where(better, scores[m], best), jnp.where(better, m, idx)
    return best, idx


def relaxed_cells(centres, radii, positions, cfg: VoronoiConfig = VoronoiConfig()):
    """Membership of every position in every relaxed cell: bool (..., N)."""
    centres = jnp.asarray(centres, jnp.float32)
    radii = jnp.broadcast_to(jnp.asarray(radii, jnp.float32), centres.shape[:-1])
    positions = jnp.asarray(positions, jnp.float32)
    n = centres.shape[-2]
    px, py = positions[..., 0], positions[..., 1]
    cx, cy = centres[..., 0], centres[..., 1]
    d2, nearest = _nearest([(px - cx[..., m]) ** 2 + (py - cy[..., m]) ** 2 for m in range(n)])
    d_min = jnp.sqrt(d2)
    r_nearest = jnp.take_along_axis(jnp.broadcast_to(radii, positions.shape[:-1] + (n,)), nearest[..., None],
                                    -1)[..., 0]
    near_boundary = d_min - r_nearest < cfg.clearance
    angles = 2 * math.pi * np.arange(cfg.circle_points) / cfg.circle_points
    rho = (cfg.margin_factor * d_min)[..., None]
    xk = px[..., None] + rho * jnp.asarray(np.cos(angles), jnp.float32)  # (..., K)
    yk = py[..., None] + rho * jnp.asarray(np.sin(angles), jnp.float32)
    sq = cx**2 + cy**2
    _, circle_nearest = _nearest([sq[..., m, None] - 2 * (xk * cx[..., m, None] + yk * cy[..., m, None])
                                  for m in range(n)])
    hit = jnp.stack([jnp.any(circle_nearest == m, axis=-1) for m in range(n)], axis=-1)
    own = nearest[..., None] == jnp.arange(n)
    return own | (hit & ~near_boundary[..., None])
