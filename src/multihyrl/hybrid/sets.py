"""The extended overlapping sets M^ext_{q,l} for any layout and set point (Sec. 4.3, App. B.2-B.3).

`Sets` holds the canonical label grid (0 = M0 only, 1 = M1 only, 2 = overlap; cached from
the SVM at 0.01 resolution, see `partition.py`), the critical points, and the distance to
the boundary of M^ext_q in the canonical frame (a Euclidean distance transform of the grid,
computed at load). Membership in any layout composes the transform h^trans of App. B.2
(target obstacle -> canonical obstacle, p* -> p*) with the relaxed Voronoi cells. All
queries are batched, jittable lookups; `Sets` is a pytree.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..config import CANONICAL_OBSTACLE, CANONICAL_SETPOINT, PAPER, config_from_dict
from ..errors import CheckpointError
from .partition import PartitionConfig
from .voronoi import VoronoiConfig, relaxed_cells

SETS_FORMAT = "multihyrl-sets/1"


def transform(obstacle, setpoint, positions, canonical_obstacle=CANONICAL_OBSTACLE,
              canonical_setpoint=CANONICAL_SETPOINT):
    """h^trans (eqs. 27-30): polar coordinates about p*, radius scaled by
    |p_ob,can - p*_can| / |p_ob - p*|, angle rotated by the canonical minus the target
    obstacle's angle (both seen from p*). Eq. 29-30's minus under the root is read as the
    Euclidean distance (docs/METHOD.md §7.3). Batched over positions (..., 2) and obstacles (..., 2)."""
    positions = jnp.asarray(positions, jnp.float32)
    setpoint = jnp.asarray(setpoint, jnp.float32)
    obstacle = jnp.asarray(obstacle, jnp.float32)
    can_ob = jnp.asarray(canonical_obstacle, jnp.float32)
    can_sp = jnp.asarray(canonical_setpoint, jnp.float32)
    rel = positions - setpoint
    ob = obstacle - setpoint
    ob_can = can_ob - can_sp
    scale = jnp.linalg.norm(ob_can) / jnp.linalg.norm(ob, axis=-1)
    r = jnp.linalg.norm(rel, axis=-1) * scale
    phi = (jnp.arctan2(rel[..., 1], rel[..., 0]) - jnp.arctan2(ob[..., 1], ob[..., 0])
           + jnp.arctan2(ob_can[1], ob_can[0]))
    return can_sp + jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi)], axis=-1)


@dataclass(frozen=True)
class Sets:
    """M^ext_{q,l}: see the module docstring. Load with `multihyrl.sets.load()`."""

    labels: jax.Array  # (n, n) int8 cache grid, rows = y, columns = x
    distance: jax.Array  # (2, m, m) distance to the boundary of M^ext_q inside it (0 outside)
    critical_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32))
    partition: PartitionConfig = field(default_factory=PartitionConfig)
    voronoi: VoronoiConfig = field(default_factory=VoronoiConfig)
    distance_extent: float = 6.0

    # ------------------------------------------------------------------ canonical frame
    def _lookup(self, grid, extent: float, points):
        n = grid.shape[-1]
        res = 2 * extent / (n - 1)
        ij = jnp.clip(jnp.round((jnp.asarray(points, jnp.float32) + extent) / res).astype(jnp.int32), 0, n - 1)
        return grid[..., ij[..., 1], ij[..., 0]]

    def label(self, points):
        """Canonical-frame label of each point (nearest cache cell; clamped beyond the grid)."""
        return self._lookup(self.labels, self.partition.cache_extent, points)

    def in_canonical(self, q, points):
        """p in M^ext_q of the canonical setting: label in {q, 2}."""
        lab = self.label(points)
        return (lab == q) | (lab == 2)

    def distance_to_boundary(self, q, positions):
        """Distance from each canonical-frame position inside M^ext_q to the set's boundary
        (0 outside; clamped to the grid beyond |x|, |y| > distance_extent)."""
        grid = jnp.take(self.distance, jnp.asarray(q, jnp.int32), axis=0)
        return self._lookup(grid, self.distance_extent, positions)

    def for_simulation(self) -> "Sets":
        """The same sets with the partition's build-only constants at their defaults. A simulation
        reads only the canonical frame (`obstacle`, `setpoint`) and the cache grid's extent;
        the rest (SVM, smoothing, S1-S5 options) made the label grid and is static, so sets that
        differ only there (the authors' and ours) would otherwise compile apart."""
        import dataclasses

        p = self.partition
        frame = PartitionConfig(obstacle=p.obstacle, obstacle_radius=p.obstacle_radius, setpoint=p.setpoint,
                                rho=p.rho, cache_resolution=p.cache_resolution, cache_extent=p.cache_extent)
        return self if frame == p else dataclasses.replace(self, partition=frame)

    # ------------------------------------------------------------------ any layout
    def with_band(self, band: float) -> "Sets":
        """The same sets under the focus rule with an overlap band of `band` metres (0: the
        paper's rule; `voronoi` module docstring, docs/METHOD.md §8.1)."""
        import dataclasses

        return dataclasses.replace(self, voronoi=dataclasses.replace(self.voronoi, band=float(band)))

    def cells(self, layout, setpoint, positions, t=0.0):
        """Relaxed Voronoi cells (App. B.3) of every obstacle: bool (..., N) (p* enters the band rule's
        release only, `voronoi.released_behind`)."""
        return relaxed_cells(layout.centres_at(t), layout.radii, positions, self.voronoi, setpoint)

    def members(self, layout, setpoint, positions, t=0.0):
        """Membership in every M^ext_{q,l}: bool (..., 2, N) (q = 0, 1; l = obstacle index)."""
        centres = layout.centres_at(t)
        positions = jnp.asarray(positions, jnp.float32)
        canon = transform(centres, setpoint, positions[..., None, :], self.partition.obstacle,
                          self.partition.setpoint)  # (..., N, 2)
        lab = self.label(canon)  # (..., N)
        cell = self.cells(layout, setpoint, positions, t)
        in0 = ((lab == 0) | (lab == 2)) & cell
        in1 = ((lab == 1) | (lab == 2)) & cell
        return jnp.stack([in0, in1], axis=-2)

    def contains(self, layout, setpoint, q, l, positions, t=0.0):
        """p in M^ext_{q,l} (obstacle index l is 0-based here; the paper counts from 1)."""
        positions = jnp.asarray(positions, jnp.float32)
        centre = jnp.take(layout.centres_at(t), jnp.asarray(l), axis=-2)
        canon = transform(centre, setpoint, positions, self.partition.obstacle, self.partition.setpoint)
        lab = self.label(canon)
        in_q = (lab == q) | (lab == 2)
        return in_q & jnp.take(self.cells(layout, setpoint, positions, t), jnp.asarray(l), axis=-1)

    def bind(self, layout, setpoint, resolution: float = 0.01, chunk: int = 1 << 20) -> "BoundSets":
        """Precompute every M^ext_{q,l} of one static layout and set point on a world raster
        (`resolution`, over the world box): membership then costs one lookup. Exact at the
        raster's points; elsewhere the nearest raster point answers (error <= resolution / sqrt 2)."""
        if not layout.is_static:
            raise ValueError("bind() needs a static layout; use contains() for moving obstacles")
        n_sets = 2 * layout.n_obstacles
        if n_sets > 32:
            raise ValueError("bind() packs 2 N memberships into 32 bits: at most 16 obstacles")
        bound = float(PAPER.world_bound)
        axis = np.linspace(-bound, bound, int(round(2 * bound / resolution)) + 1, dtype=np.float32)
        gx, gy = np.meshgrid(axis, axis)
        pts = np.column_stack([gx.ravel(), gy.ravel()])
        weights = jnp.asarray(1 << np.arange(n_sets, dtype=np.uint64), jnp.uint32).reshape(2, -1)
        pack = jax.jit(lambda s, p: jnp.sum(s.members(layout, setpoint, p).astype(jnp.uint32) * weights,
                                            axis=(-2, -1), dtype=jnp.uint32))
        bits = np.concatenate([np.asarray(pack(self, jnp.asarray(pts[i:i + chunk])))
                               for i in range(0, len(pts), chunk)])
        return BoundSets(bits=jnp.asarray(bits.reshape(gx.shape)), extent=bound, n_obstacles=layout.n_obstacles)

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path, **meta) -> Path:
        from ..files import seal
        from ..learning.checkpoint import git_commit, params_hash

        path = Path(path).with_suffix(".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {"labels": np.asarray(self.labels, np.int8),
                  "critical_points": np.asarray(self.critical_points, np.float32)}
        arrays.update({k: np.asarray(v) for k, v in meta.pop("svm", {}).items()})
        np.savez_compressed(path, **arrays)
        info = {"format": SETS_FORMAT, "sha256": params_hash(arrays),
                "partition": json.loads(json.dumps(self.partition.__dict__)),
                "voronoi": self.voronoi.__dict__, "git_commit": git_commit(), **meta}
        info = seal(json.loads(json.dumps(info)))
        path.with_suffix(".json").write_text(json.dumps(info, indent=2) + "\n")
        return path


jax.tree_util.register_dataclass(Sets, data_fields=["labels", "distance", "critical_points", "voronoi"],
                                 meta_fields=["partition", "distance_extent"])


@dataclass(frozen=True)
class BoundSets:
    """`Sets.bind(layout, setpoint)`: bit q N + l of `bits[row, col]` = membership of that
    world raster point in M^ext_{q,l} (q in {0, 1}, l 0-based)."""

    bits: jax.Array
    extent: float = 10.0
    n_obstacles: int = 1

    def _cell(self, positions):
        n = self.bits.shape[-1]
        res = 2 * self.extent / (n - 1)
        ij = jnp.clip(jnp.round((jnp.asarray(positions, jnp.float32) + self.extent) / res).astype(jnp.int32), 0, n - 1)
        return self.bits[ij[..., 1], ij[..., 0]]

    def contains(self, q, l, positions):
        shift = jnp.asarray(q, jnp.uint32) * self.n_obstacles + jnp.asarray(l, jnp.uint32)
        return ((self._cell(positions) >> shift) & 1).astype(bool)

    def members(self, positions):
        """bool (..., 2, N), like `Sets.members`."""
        bits = self._cell(positions)[..., None]
        flags = (bits >> jnp.arange(2 * self.n_obstacles, dtype=jnp.uint32)) & 1
        return flags.astype(bool).reshape(bits.shape[:-1] + (2, self.n_obstacles))


jax.tree_util.register_dataclass(BoundSets, data_fields=["bits"], meta_fields=["extent", "n_obstacles"])


def boundary_distances(labels: np.ndarray, cfg: PartitionConfig, extent: float) -> np.ndarray:
    """For q = 0, 1: the Euclidean distance transform of M^ext_q = {label in {q, 2}} on the
    cache grid restricted to [-extent, extent]^2 (the distance to the nearest cell outside)."""
    from scipy.ndimage import distance_transform_edt

    n = labels.shape[0]
    res = 2 * cfg.cache_extent / (n - 1)
    k = int(round((cfg.cache_extent - extent) / res))
    window = labels[k:n - k, k:n - k]
    out = [distance_transform_edt((window == q) | (window == 2)) * res for q in (0, 1)]
    return np.stack(out).astype(np.float32)


def outside_distances(labels: np.ndarray, cfg: PartitionConfig, extent: float) -> np.ndarray:
    """For q = 0, 1: the distance from each cell outside M^ext_q to the set (0 inside), on the
    same window as `boundary_distances`."""
    from scipy.ndimage import distance_transform_edt

    n = labels.shape[0]
    res = 2 * cfg.cache_extent / (n - 1)
    k = int(round((cfg.cache_extent - extent) / res))
    window = labels[k:n - k, k:n - k]
    out = [distance_transform_edt(~((window == q) | (window == 2))) * res for q in (0, 1)]
    return np.stack(out).astype(np.float32)


def from_arrays(labels: np.ndarray, critical_points, partition: PartitionConfig = PartitionConfig(),
                voronoi: VoronoiConfig = VoronoiConfig(), distance_extent: float = 6.0) -> Sets:
    dist = boundary_distances(labels, partition, distance_extent)
    return Sets(labels=jnp.asarray(labels, jnp.int8), distance=jnp.asarray(dist),
                critical_points=np.asarray(critical_points, np.float32), partition=partition, voronoi=voronoi,
                distance_extent=distance_extent)


def sets_path(path: str | Path | None = None) -> Path:
    """The `.npz` of a sets file (default: the shipped sets)."""
    from ..artifacts import ROOT

    return (Path(path) if path is not None else ROOT / "sets" / "sets.npz").with_suffix(".npz")


def read_sets_sidecar(path: str | Path | None = None) -> dict:
    """The JSON sidecar of a sets file: format, hash, configs, provenance."""
    from ..files import check_seal, read_json

    path = sets_path(path)
    info = read_json(path.with_suffix(".json"), "sets sidecar")
    if info.get("format") != SETS_FORMAT:
        raise CheckpointError(f"'{path}': unknown format {info.get('format')!r}")
    check_seal(info, path.with_suffix(".json"))
    return info


def load(path: str | Path | None = None) -> Sets:
    """The shipped sets (default) or a file written by `multihyrl partition`, hash-checked."""
    from ..files import read_npz
    from ..learning.checkpoint import params_hash

    path = sets_path(path)
    if not path.exists():
        raise CheckpointError(f"no sets file '{path}' (build one with `multihyrl partition`)")
    info = read_sets_sidecar(path)
    arrays = read_npz(path, "sets")
    if params_hash(arrays) != info.get("sha256"):
        raise CheckpointError(f"'{path}' does not match its sidecar's hash (corrupt or replaced)")
    if "labels" not in arrays or "critical_points" not in arrays:
        raise CheckpointError(f"'{path}' lacks the labels / critical_points arrays of a sets file")
    # files from before these options: pure SVM labels, S3 stopped at the obstacle
    fields = {"keep_rough_overlap": False, "s3_outside_obstacle": True, **info["partition"]}
    partition = config_from_dict(PartitionConfig, fields)
    return from_arrays(arrays["labels"], arrays["critical_points"], partition,
                       config_from_dict(VoronoiConfig, info["voronoi"]))


def certified_budgets(sets: Sets, layout, setpoint=None, resolution: float = 0.02) -> dict:
    """The noise budgets below which q and lambda cannot chatter while the true position stays put.

    A perturbation with |dp_x|, |dp_y| <= eps_p moves the perceived position at most sqrt(2) eps_p
    from the true one, so two perceived positions are at most 2 sqrt(2) eps_p apart. q jumps from 0
    to 1 only in M^ext_1 \\ M^ext_0 and back only in M^ext_0 \\ M^ext_1 (of the focused obstacle),
    so q cannot chatter if those two regions are more than 2 sqrt(2) eps_p apart: eps*_q = gap_q /
    (2 sqrt 2), gap_q the narrowest world-frame gap between them over the obstacles. Likewise lambda
    between obstacles l and m needs D^fcs_l \\ D^fcs_m and D^fcs_m \\ D^fcs_l in turn: eps*_lambda =
    gap_lambda / (2 sqrt 2) over the pairs. Gaps are measured on a world raster of `resolution`
    (exact to one cell) with a Euclidean distance transform; only points inside the world count.

    Under the band rule (`voronoi`, Gamma = the nearest obstacle) lambda jumps from l to m only
    where p is outside D^fcs_l and m is the nearest obstacle, so the pair's gap is measured between
    those regions for (l, m) and (m, l); the rule's bound beta / (4 sqrt 2) is reported beside it
    (`eps_star_lambda_bound`: the release of an obstacle behind the vehicle halves the band's
    beta / (2 sqrt 2), docs/METHOD.md §8.1).

    Obstacles are numbered from 1 in the record (`gap_q_per_obstacle`'s keys, the pairs), as in messages and
    figures (docs/CONVENTIONS.md).
    """
    from scipy.ndimage import distance_transform_edt

    setpoint = layout.setpoint if setpoint is None else setpoint
    bound = sets.bind(layout, jnp.asarray(setpoint, jnp.float32), resolution=resolution)
    n = layout.n_obstacles
    bits = np.asarray(bound.bits)
    members = ((bits[..., None] >> np.arange(2 * n, dtype=np.uint32)) & 1).astype(bool).reshape(bits.shape + (2, n))
    res = 2 * bound.extent / (bits.shape[0] - 1)

    def gap(a: np.ndarray, b: np.ndarray) -> float:
        if not a.any() or not b.any():
            return float("inf")
        # every point of a and b lies in their bounding box, so the distance transform of that crop
        # is the whole raster's there (exact, and a fraction of the cost for sets far from the edges)
        rows, cols = np.nonzero(np.any(a | b, axis=1))[0], np.nonzero(np.any(a | b, axis=0))[0]
        crop = np.s_[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
        return float(np.min(distance_transform_edt(~a[crop])[b[crop]]) * res)

    q_gaps = [gap(members[..., 0, l] & ~members[..., 1, l], members[..., 1, l] & ~members[..., 0, l]) for l in range(n)]
    focus = members[..., 0, :] | members[..., 1, :]
    band = sets.voronoi.nearest_first
    if band:
        from .voronoi import boundary_gaps

        axis = np.linspace(-bound.extent, bound.extent, bits.shape[0], dtype=np.float32)
        gx, gy = np.meshgrid(axis, axis)
        nearest = np.asarray(jnp.argmin(boundary_gaps(layout.centres_at(0.0), layout.radii,
                                                      jnp.asarray(np.stack([gx, gy], -1))), axis=-1))
    pairs = {}
    for l in range(n):
        for m in range(l + 1, n):
            if band:  # jumps l -> m and m -> l
                g = gap(~focus[..., l] & (nearest == m), ~focus[..., m] & (nearest == l))
            else:
                g = gap(focus[..., l] & ~focus[..., m], focus[..., m] & ~focus[..., l])
            if np.isfinite(g):
                pairs[(l + 1, m + 1)] = g
    scale = 2 * np.sqrt(2)
    q_gap, (lam_pair, lam_gap) = min(q_gaps), min(pairs.items(), key=lambda kv: kv[1]) if pairs else ((0, 0), np.inf)
    return {"layout": layout.name, "resolution": resolution, "gap_q": round(q_gap, 4),
            "eps_star_q": round(float(q_gap / scale), 4),
            "gap_q_per_obstacle": {str(l + 1): round(g, 4) for l, g in enumerate(q_gaps)},
            "gap_lambda": round(float(lam_gap), 4), "eps_star_lambda": round(float(lam_gap) / scale, 4),
            "narrowest_lambda_pair": list(lam_pair),
            "gap_lambda_per_pair": {f"{a}-{b}": round(g, 4) for (a, b), g in pairs.items()},
            "focus_rule": f"band {sets.voronoi.band:g}" if band else "relaxed (App. B.3)",
            **({"eps_star_lambda_bound": round(sets.voronoi.band / (2 * scale), 4)} if band else {})}
