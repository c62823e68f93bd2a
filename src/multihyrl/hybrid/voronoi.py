"""The relaxed Voronoi partition of App. B.3 (DESIGN.md §5).

p belongs to cell l if l is its nearest obstacle centre; otherwise it does not if p lies
within sqrt(2) w_bev / 2 of the boundary of its nearest obstacle; otherwise it does if any
of 50 points on the circle of radius 0.75 x (distance to the nearest centre) around p has l
as its nearest centre. Cells overlap, which keeps the supervisor free of Zeno behaviour.

Vectorised exactly: the nearest centre of a circle point x_k = p + rho u_k minimises
|c_m|^2 - 2 x_k . c_m = (|c_m|^2 - 2 p . c_m) - 2 rho (u_k . c_m), so one fused
multiply-add per (circle point, centre) decides all N cells at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax.numpy as jnp


@dataclass(frozen=True)
class VoronoiConfig:
    margin_factor: float = 0.75
    circle_points: int = 50
    clearance: float = math.sqrt(2) * 2.0 / 2  # sqrt(2) w_bev / 2


def relaxed_cells(centres, radii, positions, cfg: VoronoiConfig = VoronoiConfig()):
    """Membership of every position in every relaxed cell: bool (..., N)."""
    centres = jnp.asarray(centres, jnp.float32)
    radii = jnp.asarray(radii, jnp.float32)
    positions = jnp.asarray(positions, jnp.float32)
    n = centres.shape[-2]
    dist = jnp.linalg.norm(positions[..., None, :] - centres, axis=-1)  # (..., N)
    nearest = jnp.argmin(dist, axis=-1)
    d_min = jnp.min(dist, axis=-1)
    r_nearest = jnp.take_along_axis(jnp.broadcast_to(radii, dist.shape), nearest[..., None], -1)[..., 0]
    near_boundary = d_min - r_nearest < cfg.clearance
    angles = 2 * jnp.pi * jnp.arange(cfg.circle_points) / cfg.circle_points
    unit = jnp.stack([jnp.cos(angles), jnp.sin(angles)], axis=-1)  # (K, 2)
    uc = jnp.einsum("kd,...nd->...kn", unit, centres)  # (K, N) (or batched centres)
    base = jnp.sum(centres**2, axis=-1) - 2 * jnp.einsum("...d,...nd->...n", positions, centres)  # (..., N)
    rho = cfg.margin_factor * d_min
    score = base[..., None, :] - 2 * rho[..., None, None] * uc  # (..., K, N)
    circle_nearest = jnp.argmin(score, axis=-1)  # (..., K)
    hit = jnp.any(circle_nearest[..., :, None] == jnp.arange(n), axis=-2)  # (..., N)
    own = nearest[..., None] == jnp.arange(n)
    return own | (hit & ~near_boundary[..., None])
