"""The relaxed Voronoi partition of App. B.3 (docs/METHOD.md §8).

p belongs to cell l if l is its nearest obstacle centre; otherwise it does not if p lies
within sqrt(2) w_bev / 2 of the boundary of its nearest obstacle; otherwise it does if any
of 50 points on the circle of radius 0.75 x (distance to the nearest centre) around p has l
as its nearest centre. Cells overlap, which keeps the supervisor free of Zeno behaviour.

The paper's rule leaves no overlap within sqrt(2) w_bev / 2 of an obstacle, so between two
obstacles closer than 2 (r + sqrt(2) w_bev / 2) the cells only touch along the bisector and a
perturbed position can flip lambda at every sample. The optional *band rule* (not in the paper;
docs/METHOD.md §8.1), `band` = beta > 0, replaces the circle test: cell l holds every point whose
boundary distance to obstacle l is within beta of the nearest one's, d_l(p) <= min_m d_m(p) +
beta, and the supervisor's Gamma picks the nearest obstacle. Leaving l for m then needs
d_l - d_m > beta, coming back d_m - d_l > beta: d_l - d_m, whose gradient has norm <= 2, changes
by more than 2 beta, so the perceived position moves more than beta (`sets.certified_budgets` measures
it on the actual cells; the release below halves it).

The band rule releases an obstacle that is behind the vehicle (`released_behind`): obstacle l is behind
where |p - p*| < |c_l - p*| - r_l (every point of it is farther from p* than the vehicle, so it cannot
block the straight way to p*), and cell l then drops p while the nearest obstacle is not behind. Without
the release the band could hold lambda on an obstacle already passed while a partner obstacle in front
is nearer by less than beta, and pi_lambda, which meets partner obstacles in its image only, can stall in
front of it (docs/METHOD.md §8.1). The regions "behind" of all obstacles are discs about p*, nested, so
of two obstacles at most one can be released in favour of the other: the release adds no chatter between
two obstacles behind. A released jump l -> m happens where d_l - d_m >= 0 and the way back where
d_m - d_l > beta, so the certified budget becomes beta / (4 sqrt 2), half of the band's alone.

Vectorised exactly, and unrolled over the (static) obstacle count so that everything is one
elementwise kernel over the batch and the circle points: the nearest centre of a circle point
x_k = p + rho u_k minimises |c_m|^2 - 2 x_k . c_m (two fused multiply-adds per pair).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ..config import PAPER


@dataclass(frozen=True)
class VoronoiConfig:
    """The relaxed Voronoi rule's constants (App. B.3; docs/METHOD.md §8)."""

    margin_factor: float = 0.75  # circle radius / distance to the nearest centre
    circle_points: int = 50
    clearance: float = PAPER.visibility_radius  # sqrt(2) w_bev / 2
    band: float = 0.0  # beta (m) of the band rule; 0 = the paper's relaxed rule

    @property
    def nearest_first(self):
        """Whether Gamma picks the nearest obstacle (the band rule) instead of a uniform choice
        (a bool; a traced one inside a jitted function, where `band` is data)."""
        return self.band > 0


jax.tree_util.register_dataclass(VoronoiConfig, data_fields=["band"],
                                 meta_fields=["margin_factor", "circle_points", "clearance"])


def _nearest(scores):
    """Running argmin over a list of equally shaped arrays (first index wins ties, like argmin)."""
    best, idx = scores[0], jnp.zeros(scores[0].shape, jnp.int32)
    for m in range(1, len(scores)):
        better = scores[m] < best
        best, idx = jnp.where(better, scores[m], best), jnp.where(better, m, idx)
    return best, idx


def relaxed_cells(centres, radii, positions, cfg: VoronoiConfig = VoronoiConfig(), setpoint=None):
    """Membership of every position in every relaxed cell: bool (..., N). Under the band rule, with
    `setpoint` p* given, an obstacle behind the vehicle is released (`released_behind`)."""
    centres = jnp.asarray(centres, jnp.float32)
    radii = jnp.broadcast_to(jnp.asarray(radii, jnp.float32), centres.shape[:-1])
    positions = jnp.asarray(positions, jnp.float32)
    gaps = boundary_gaps(centres, radii, positions)
    within_band = gaps <= jnp.min(gaps, axis=-1, keepdims=True) + cfg.band
    if setpoint is not None:
        within_band = within_band & ~released_behind(centres, radii, positions, setpoint, gaps)
    # `band` is data (traced): both rules share one compilation, and band > 0 picks the band rule
    return jnp.where(jnp.asarray(cfg.band) > 0, within_band, _relaxed(centres, radii, positions, cfg))


def _relaxed(centres, radii, positions, cfg: VoronoiConfig):
    """The relaxed Voronoi rule of App. B.3: bool (..., N)."""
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


def released_behind(centres, radii, positions, setpoint, gaps):
    """The band rule's release: bool (..., N), obstacle l behind the vehicle, |p - p*| < |c_l - p*| - r_l,
    while the nearest obstacle (least `gaps`, d_m(p)) is not behind (module docstring)."""
    setpoint = jnp.asarray(setpoint, jnp.float32)
    to_goal = jnp.linalg.norm(positions - setpoint, axis=-1)[..., None]  # (..., 1)
    behind = to_goal < jnp.linalg.norm(centres - setpoint[..., None, :], axis=-1) - radii  # (..., N)
    nearest = jnp.argmin(gaps, axis=-1)[..., None]
    return behind & ~jnp.take_along_axis(behind, nearest, axis=-1)


def boundary_gaps(centres, radii, positions):
    """d_l(p) = |p - c_l| - r_l for every obstacle: (..., N)."""
    centres = jnp.asarray(centres, jnp.float32)
    radii = jnp.broadcast_to(jnp.asarray(radii, jnp.float32), centres.shape[:-1])
    positions = jnp.asarray(positions, jnp.float32)
    return jnp.linalg.norm(positions[..., None, :] - centres, axis=-1) - radii
