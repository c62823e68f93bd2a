"""Partition of the canonical setting into overlapping sets (Sec. 4.3; docs/METHOD.md §7).

Labels: 2 = overlap M0 ∩ M1 (regions S1-S3), 0 = M0 only (S4, above the centre line),
1 = M1 only (S5, below). M^ext_q = {label in {q, 2}}.

- S1: the smoothed critical set M^sigma = Conv(M* + rho B) (each critical point dilated
  by rho, sampled at 100 angles, then the convex hull); its centre p_c is the centroid of the
  hull's vertices.
- S2: |p - p*| < c5 with c5 = min(2, distance from p* to the obstacle boundary).
- S3: |p_y - y_c(p_x)| < c6 = 0.2, y_c the quadratic through p_c, the obstacle centre and p*.
  The band runs through the obstacle, as docs/METHOD.md §7.4 explains and as the authors' released
  SVM has it (36 of its overlap support vectors lie inside the obstacle). Sec. 4.3's text adds
  "and not inside the obstacle"; that matters because h^trans (B.2) shrinks the world around a
  far obstacle, mapping points up to ~0.8 behind it (from p*) into the canonical obstacle,
  where the text's labels would put M0-only and M1-only side by side with no overlap (and the
  supervisor would chatter). `s3_outside_obstacle=True` gives the text's version.

An RBF SVM (gamma 'auto') fitted on a 300 x 300 labelled grid over [-6, 6]^2 smooths the
boundaries. Deviation (documented in the README): by default the rough overlap S1-S3 is kept
in the overlap after smoothing (`keep_rough_overlap`), because the RBF smoothing pulls the
edge of S2 inward (the pure SVM output holds the disc around p* only to radius 1.4536, not
1.5) and Sec. 4.3 wants M^sigma and that disc inside M0 ∩ M1; this only adds overlap, so the
overlap width can only grow. `keep_rough_overlap=False` (`multihyrl partition --pure-svm`)
gives the paper's pure SVM labels. Hot paths never call the SVM: its decision is evaluated once (in JAX, from the
support vectors, one-vs-one votes exactly as scikit-learn's `predict`) on a cached grid of
0.01 resolution, and queries look the grid up. Beyond the SVM's training square the cache
holds the rough labels S1-S5 themselves (the SVM has no data there to smooth).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ..config import CANONICAL_OBSTACLE, CANONICAL_SETPOINT, PAPER
from ..parsing import ranged


@dataclass(frozen=True)
class PartitionConfig:
    """The partition's constants (docs/METHOD.md §7), the canonical setting, and the cache grid."""

    obstacle: tuple[float, float] = CANONICAL_OBSTACLE
    obstacle_radius: float = ranged(PAPER.obstacle_radius, 0, exclusive=True)
    setpoint: tuple[float, float] = CANONICAL_SETPOINT
    rho: float = ranged(0.5, 0, exclusive=True)
    dilation_angles: int = ranged(100, 1)
    c5_max: float = ranged(2.0, 0, exclusive=True)
    c6: float = ranged(0.2, 0, exclusive=True)
    grid: int = ranged(300, 2)
    extent: float = ranged(6.0, 0, exclusive=True)
    svm_C: float = ranged(1.0, 0, exclusive=True)
    svm_gamma: str | float = "auto"
    keep_rough_overlap: bool = True  # label 2 wherever S1-S3 say so, after smoothing (a deviation)
    s3_outside_obstacle: bool = False  # True: the S3 band stops at the obstacle (Sec. 4.3's text)
    cache_resolution: float = ranged(0.01, 0, exclusive=True)
    # covers every world point mapped into the canonical frame (B.2)
    cache_extent: float = ranged(15.0, 0, exclusive=True)

    def replace(self, **changes) -> "PartitionConfig":
        return dataclasses.replace(self, **changes)

    @property
    def c5(self) -> float:
        d = np.hypot(self.setpoint[0] - self.obstacle[0], self.setpoint[1] - self.obstacle[1]) - self.obstacle_radius
        return min(self.c5_max, float(d))


def smoothed_hull(critical_points: np.ndarray, cfg: PartitionConfig):
    """M^sigma's hull (scipy ConvexHull) and its centre p_c (centroid of the hull vertices)."""
    from scipy.spatial import ConvexHull

    angles = 2 * np.pi * np.arange(cfg.dilation_angles) / cfg.dilation_angles
    ring = cfg.rho * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    cloud = (np.asarray(critical_points, np.float64)[:, None, :] + ring[None]).reshape(-1, 2)
    hull = ConvexHull(cloud)
    return hull, cloud[hull.vertices].mean(axis=0)


def in_hull(hull, points: np.ndarray) -> np.ndarray:
    """Points inside a scipy ConvexHull (its facet equations)."""
    eq = hull.equations
    return np.all(points @ eq[:, :2].T + eq[:, 2] <= 1e-12, axis=-1)


def centre_line(p_c, cfg: PartitionConfig) -> np.ndarray:
    """Coefficients (a, b, c) of y_c(x) = a x^2 + b x + c through p_c, the obstacle and p*."""
    xs = np.array([p_c[0], cfg.obstacle[0], cfg.setpoint[0]])
    ys = np.array([p_c[1], cfg.obstacle[1], cfg.setpoint[1]])
    return np.polyfit(xs, ys, 2)


def rough_labels(points: np.ndarray, hull, line: np.ndarray, cfg: PartitionConfig) -> np.ndarray:
    """The regions S1-S5 as labels 2 (S1-S3), 0 (S4, above y_c) and 1 (S5, below)."""
    points = np.asarray(points, np.float64)
    yc = np.polyval(line, points[:, 0])
    outside_obstacle = np.hypot(points[:, 0] - cfg.obstacle[0], points[:, 1] - cfg.obstacle[1]) > cfg.obstacle_radius
    s1 = in_hull(hull, points)
    s2 = np.hypot(points[:, 0] - cfg.setpoint[0], points[:, 1] - cfg.setpoint[1]) < cfg.c5
    s3 = np.abs(points[:, 1] - yc) < cfg.c6
    if cfg.s3_outside_obstacle:
        s3 &= outside_obstacle
    return np.where(s1 | s2 | s3, 2, np.where(points[:, 1] > yc, 0, 1)).astype(np.int8)


def training_grid(cfg: PartitionConfig) -> np.ndarray:
    axis = np.linspace(-cfg.extent, cfg.extent, cfg.grid)
    gx, gy = np.meshgrid(axis, axis)
    return np.column_stack([gx.ravel(), gy.ravel()])


def fit_svm(points: np.ndarray, labels: np.ndarray, cfg: PartitionConfig):
    from sklearn.svm import SVC

    return SVC(kernel="rbf", gamma=cfg.svm_gamma, C=cfg.svm_C).fit(points, labels)


def svm_arrays(svm) -> dict:
    """The fitted SVC as plain arrays (the same layout as the authors' `sets.npz`)."""
    return {"support_vectors": np.asarray(svm.support_vectors_, np.float64),
            "dual_coef": np.asarray(svm.dual_coef_, np.float64), "intercept": np.asarray(svm.intercept_, np.float64),
            "n_support": np.asarray(svm.n_support_, np.int64), "classes": np.asarray(svm.classes_, np.int64),
            "gamma": np.float64(svm._gamma)}


def svm_predict(svm: dict, points, chunk: int = 65536) -> np.ndarray:
    """scikit-learn's one-vs-one `predict` for 3 classes, from the arrays, in JAX (chunked).

    Pair (i, j) in the order (0,1), (0,2), (1,2): sum_{s in i} dual_coef[j-1, s] K(x, s) +
    sum_{s in j} dual_coef[i, s] K(x, s) + intercept[pair]; positive votes i, else j; the most
    votes wins, ties to the lower class.
    """
    sv = jnp.asarray(svm["support_vectors"], jnp.float32)
    dual = jnp.asarray(svm["dual_coef"], jnp.float32)
    intercept = jnp.asarray(svm["intercept"], jnp.float32)
    classes = np.asarray(svm["classes"])
    starts = np.concatenate([[0], np.cumsum(svm["n_support"])])
    n_cls = len(classes)
    pairs = [(i, j) for i in range(n_cls) for j in range(i + 1, n_cls)]
    member = np.zeros((n_cls, sv.shape[0]), np.float32)
    for c in range(n_cls):
        member[c, starts[c]:starts[c + 1]] = 1.0
    member = jnp.asarray(member)
    gamma = float(svm["gamma"])

    @jax.jit
    def predict(x):
        d2 = jnp.sum(x**2, 1)[:, None] + jnp.sum(sv**2, 1)[None] - 2 * x @ sv.T
        k = jnp.exp(-gamma * jnp.maximum(d2, 0.0))
        votes = jnp.zeros((x.shape[0], n_cls), jnp.int32)
        for p, (i, j) in enumerate(pairs):
            coef = dual[j - 1] * member[i] + dual[i] * member[j]
            dec = k @ coef + intercept[p]
            votes = votes.at[:, i].add(dec > 0).at[:, j].add(dec <= 0)
        return jnp.argmax(votes, axis=1)  # argmax picks the lowest index on ties

    points = np.asarray(points, np.float32)
    out = [np.asarray(predict(jnp.asarray(points[s:s + chunk]))) for s in range(0, len(points), chunk)]
    return classes[np.concatenate(out)].astype(np.int8)


def cache_axis(cfg: PartitionConfig) -> np.ndarray:
    n = int(round(2 * cfg.cache_extent / cfg.cache_resolution)) + 1
    return np.linspace(-cfg.cache_extent, cfg.cache_extent, n)


def label_cache(svm: dict, hull, line: np.ndarray, cfg: PartitionConfig, progress: bool = True) -> np.ndarray:
    """Labels on the cache grid (rows = y, columns = x): the SVM inside its training square,
    the rough labels S1-S5 outside it; with `keep_rough_overlap`, S1-S3 stay label 2."""
    axis = cache_axis(cfg)
    gx, gy = np.meshgrid(axis, axis)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    rough = rough_labels(pts, hull, line, cfg)
    labels = rough.copy()
    inside = np.all(np.abs(pts) <= cfg.extent, axis=1)
    labels[inside] = svm_predict(svm, pts[inside])
    labels = labels.reshape(gx.shape)
    if cfg.keep_rough_overlap:
        # S1-S3 dilated by one cell, so that the nearest-cell lookup of every point of S1-S3 answers 2
        from scipy.ndimage import binary_dilation

        labels[binary_dilation(rough.reshape(gx.shape) == 2, structure=np.ones((3, 3), bool))] = 2
    return labels


def minimum_overlap_width(labels: np.ndarray, cfg: PartitionConfig, clearance: float | None = 0.0) -> float:
    """The narrowest part of the overlap M0 ∩ M1 between M0 \\ M1 and M1 \\ M0 inside the SVM's
    square: the smallest distance from a label-0 cell to a label-1 cell, both at least `clearance`
    outside the obstacle, or anywhere with `clearance=None` (the canonical obstacle's inside
    matters too: h^trans maps free space behind a far obstacle there)."""
    from scipy.ndimage import distance_transform_edt

    n = labels.shape[0]
    res = 2 * cfg.cache_extent / (n - 1)
    k = int(round((cfg.cache_extent - cfg.extent) / res))
    window = labels[k:n - k, k:n - k]
    axis = cache_axis(cfg)[k:n - k]
    gx, gy = np.meshgrid(axis, axis)
    free = (np.hypot(gx - cfg.obstacle[0], gy - cfg.obstacle[1]) > cfg.obstacle_radius + clearance
            if clearance is not None else np.ones_like(gx, bool))
    to_one = distance_transform_edt(~((window == 1) & free)) * res
    return float(to_one[(window == 0) & free].min())


def overlap_disc_radius(labels: np.ndarray, cfg: PartitionConfig) -> float:
    """The largest r such that the open disc |p - p*| < r lies in the overlap (label 2) on the cache grid."""
    axis = cache_axis(cfg)
    gx, gy = np.meshgrid(axis, axis)
    return float(np.hypot(gx - cfg.setpoint[0], gy - cfg.setpoint[1])[labels != 2].min())


def build(critical_points: np.ndarray, cfg: PartitionConfig = PartitionConfig(), progress: bool = True) -> dict:
    """Everything `multihyrl partition` computes: labels, SVM, cache grid, statistics."""
    import sys
    import time

    t0 = time.perf_counter()

    def stage(text: str) -> None:
        if progress:
            print(f"partition [{time.perf_counter() - t0:5.1f} s] {text}", file=sys.stderr, flush=True)

    stage(f"rough labels S1-S5 on the {cfg.grid} x {cfg.grid} training grid")
    hull, p_c = smoothed_hull(critical_points, cfg)
    line = centre_line(p_c, cfg)
    pts = training_grid(cfg)
    rough = rough_labels(pts, hull, line, cfg)
    stage("fitting the RBF SVM")
    svm = fit_svm(pts, rough, cfg)
    arrays = svm_arrays(svm)
    fitted = svm_predict(arrays, pts)  # the SVM alone, for its accuracy
    stage(f"SVM labels on the {cfg.cache_resolution:g} cache grid over [-{cfg.cache_extent:g}, {cfg.cache_extent:g}]^2")
    cache = label_cache(arrays, hull, line, cfg, progress)
    stage("overlap statistics")
    stats = {"critical_points": int(len(critical_points)), "support_vectors": int(len(arrays["support_vectors"])),
             "n_support": arrays["n_support"].tolist(), "training_accuracy": float(np.mean(fitted == rough)),
             "training_label_counts": np.bincount(rough, minlength=3).tolist(),
             "centre": p_c.tolist(), "centre_line": line.tolist(),
             "minimum_overlap_width": minimum_overlap_width(cache, cfg),
             "minimum_overlap_width_clearance_0.25": minimum_overlap_width(cache, cfg, 0.25),
             "minimum_overlap_width_everywhere": minimum_overlap_width(cache, cfg, None),
             "overlap_disc_radius": overlap_disc_radius(cache, cfg), "keep_rough_overlap": cfg.keep_rough_overlap,
             "seconds": time.perf_counter() - t0}
    return {"labels": cache, "svm": arrays, "stats": stats, "hull_vertices": hull.points[hull.vertices]}
