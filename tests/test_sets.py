"""Sec. 4.2-4.3: Algorithm 2, the divergence measure, h^trans, the relaxed Voronoi cells, the
SVM in JAX, and the shipped critical points and sets."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from multihyrl import layouts
from multihyrl import sets as S
from multihyrl.artifacts import ROOT
from multihyrl.hybrid import partition as P
from multihyrl.hybrid.critical import divergence, load_critical_points, symmetric_pairs
from multihyrl.hybrid.sets import from_arrays
from multihyrl.hybrid.voronoi import relaxed_cells


def test_symmetric_pairs():
    centres = jnp.array([[-4.0, 0.1], [-3.0, -0.5]])
    z1, z2 = symmetric_pairs(jax.random.PRNGKey(0), centres, 0.2, 5)
    assert z1.shape == (2, 5, 2)
    np.testing.assert_allclose(np.asarray(z1 + z2) / 2, np.repeat(np.asarray(centres)[:, None], 5, 1), atol=1e-6)
    assert float(jnp.max(jnp.abs(z1 - centres[:, None]))) <= 0.2
    assert float(jnp.std(z1 - z2)) > 0.05  # random, not degenerate


def test_divergence_by_hand():
    t = np.arange(0, 11)[:, None] * 0.1
    a = np.concatenate([t, np.zeros_like(t)], 1)
    parallel = a + np.array([0.0, 0.3])
    assert float(divergence(a, parallel, 0.1)) == pytest.approx(0.0, abs=1e-7)
    apart = np.concatenate([t, 0.3 + t], 1)  # gap grows by 0.1 per step: sum_k 0.1 k * dt
    assert float(divergence(a, apart, 0.1)) == pytest.approx(sum(0.1 * k for k in range(11)) * 0.1, rel=1e-5)
    closer = np.concatenate([t, 0.3 - 0.5 * t], 1)  # converging pairs contribute nothing
    assert float(divergence(a, closer, 0.1)) == pytest.approx(0.0, abs=1e-7)


def test_transform_maps_obstacle_and_setpoint():
    rng = np.random.default_rng(0)
    for _ in range(20):
        sp = rng.uniform(-3, 3, 2)
        ob = sp + rng.uniform(2, 6) * np.array([math.cos(a := rng.uniform(-np.pi, np.pi)), math.sin(a)])
        np.testing.assert_allclose(np.asarray(S.transform(ob, sp, ob)), [-2.0, 0.0], atol=1e-4)
        np.testing.assert_allclose(np.asarray(S.transform(ob, sp, sp)), [0.0, 0.0], atol=1e-5)
    pts = rng.uniform(-5, 5, (50, 2))
    np.testing.assert_allclose(np.asarray(S.transform((-2.0, 0.0), (0.0, 0.0), pts)), pts, atol=1e-5)  # identity
    # a rotation by 180 degrees and a scale of 1/2
    np.testing.assert_allclose(np.asarray(S.transform((4.0, 0.0), (0.0, 0.0), [[2.0, 1.0]])), [[-1.0, -0.5]],
                               atol=1e-5)


def test_relaxed_voronoi():
    centres = np.array([[-3.0, 0.0], [3.0, 0.0]])
    radii = np.array([0.5, 0.5])
    cells = lambda p: np.asarray(relaxed_cells(centres, radii, np.asarray(p, np.float32)))  # noqa: E731
    # nearest to A = obstacle 0, far from it (2.9 > sqrt(2) + r): the circle of radius 0.75 * 2.9 reaches B's cell
    assert cells([[-0.1, 0.0]]).tolist() == [[True, True]]
    # within sqrt(2) w/2 of B's boundary (B nearest): never in A's cell
    assert cells([[1.2, 0.0]]).tolist() == [[False, True]]
    assert cells([[3.0, 1.8]]).tolist() == [[False, True]]
    # deep in A's half and far away: only A (the circle does not reach the bisector)
    assert cells([[-8.0, 0.0]]).tolist() == [[True, False]]
    # every point is in the cell of its nearest centre
    pts = np.random.default_rng(1).uniform(-9, 9, (2000, 2)).astype(np.float32)
    nearest = np.argmin(np.linalg.norm(pts[:, None] - centres, axis=-1), 1)
    assert np.all(cells(pts)[np.arange(len(pts)), nearest])


def test_svm_predict_matches_scikit_learn():
    rng = np.random.default_rng(0)
    x = rng.uniform(-3, 3, (600, 2))
    y = np.where(x[:, 1] > 0.3 * x[:, 0] ** 2 - 1, 0, 1)
    y[np.abs(x[:, 1] - 0.3 * x[:, 0] ** 2 + 1) < 0.3] = 2
    cfg = P.PartitionConfig()
    svm = P.fit_svm(x, y, cfg)
    q = rng.uniform(-4, 4, (3000, 2))
    np.testing.assert_array_equal(P.svm_predict(P.svm_arrays(svm), q), svm.predict(q))


def test_rough_labels_regions():
    cp = np.array([[-4.0, 0.0], [-3.5, 0.1], [-4.5, -0.1]])
    cfg = P.PartitionConfig()
    hull, pc = P.smoothed_hull(cp, cfg)
    line = P.centre_line(pc, cfg)
    assert np.polyval(line, -2.0) == pytest.approx(0.0, abs=1e-9)
    assert np.polyval(line, 0.0) == pytest.approx(0, abs=1e-9)
    lab = P.rough_labels(np.array([[-4.0, 0.3], [0.5, 0.5], [-1.0, 0.1], [3.0, 3.0], [3.0, -3.0], [-2.0, 0.1]]),
                         hull, line, cfg)
    # S1 (hull), S2 (near p*), S3 (centre line), S4 (above), S5 (below), S3 inside the obstacle
    assert lab.tolist() == [2, 2, 2, 0, 1, 2]
    # Sec. 4.3's text: the band stops at the obstacle, whose inside is labelled by side
    text = P.rough_labels(np.array([[-2.0, 0.1], [-2.0, -0.1], [-2.6, 0.1]]), hull, line,
                          cfg.replace(s3_outside_obstacle=True))
    assert text.tolist() == [0, 1, 2]


def test_label_cache_keeps_the_rough_overlap():
    """keep_rough_overlap: S1-S3 stay label 2 after smoothing, nothing else changes; the pure
    SVM labels are the paper's (checked on a coarse grid)."""
    cp = np.array([[-4.0, 0.0], [-3.5, 0.1], [-4.5, -0.1]])
    keep = P.PartitionConfig(grid=60, cache_resolution=0.05, cache_extent=8.0)
    pure = keep.replace(keep_rough_overlap=False)
    hull, pc = P.smoothed_hull(cp, keep)
    line = P.centre_line(pc, keep)
    pts = P.training_grid(keep)
    svm = P.svm_arrays(P.fit_svm(pts, P.rough_labels(pts, hull, line, keep), keep))
    with_rough, svm_only = P.label_cache(svm, hull, line, keep), P.label_cache(svm, hull, line, pure)
    axis = P.cache_axis(keep)
    gx, gy = np.meshgrid(axis, axis)
    rough = P.rough_labels(np.column_stack([gx.ravel(), gy.ravel()]), hull, line, keep).reshape(gx.shape)
    assert np.all(with_rough[rough == 2] == 2)
    changed = with_rough != svm_only  # only towards 2, and only on S1-S3 or next to it (one-cell dilation)
    assert np.all(with_rough[changed] == 2)
    near = np.zeros_like(rough, bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            near |= np.roll(np.roll(rough == 2, di, 0), dj, 1)
    assert np.all(near[changed])
    # every point of S1-S3 (not just the cell centres) looks up as overlap
    sets = from_arrays(with_rough, cp, keep, distance_extent=6.0)
    rng = np.random.default_rng(1)
    pts = rng.uniform(-6, 6, (20000, 2))
    in_rough = P.rough_labels(pts, hull, line, keep) == 2
    assert np.all(np.asarray(sets.label(pts[in_rough])) == 2)
    assert P.overlap_disc_radius(with_rough, keep) >= keep.c5
    assert P.minimum_overlap_width(with_rough, keep) >= P.minimum_overlap_width(svm_only, pure)


SHIPPED = pytest.mark.skipif(not (ROOT / "sets" / "sets.npz").exists(), reason="sets not shipped")


@SHIPPED
def test_shipped_critical_points_and_overlap():
    cp = load_critical_points()["critical_points"]
    assert len(cp) >= 5
    assert np.all((cp[:, 0] >= -5.0) & (cp[:, 0] <= -2.5)) and np.all(np.abs(cp[:, 1]) < 0.6)
    sets = S.load()
    assert np.all(np.asarray(sets.label(cp)) == 2)
    # S2: the open disc |p - p*| < 1.5 lies in the overlap (kept after smoothing, README)
    rng = np.random.default_rng(0)
    r = 1.5 * np.sqrt(rng.uniform(0, 1, 20000)) * (1 - 1e-3)
    a = rng.uniform(-np.pi, np.pi, 20000)
    disc = np.column_stack([r * np.cos(a), r * np.sin(a)])
    assert np.all(np.asarray(sets.label(disc)) == 2)
    assert P.overlap_disc_radius(np.asarray(sets.labels), sets.partition) >= 1.5 - 1e-9
    # the S3 band runs through the obstacle (docs/METHOD.md §7.4): the overlap is wider than the
    # largest perceived jump of the paper's noise mapped into the canonical frame
    assert P.minimum_overlap_width(np.asarray(sets.labels), sets.partition, None) > 0.35
    inside = np.array([[-2.0, 0.0], [-2.4, 0.05], [-1.6, -0.05]])
    assert np.all(np.asarray(sets.label(inside)) == 2)


@SHIPPED
@pytest.mark.parametrize("name", ["paper-4", "paper-8", "paper-10"])
def test_shipped_sets_cover_the_world(name):
    sets = S.load()
    layout = layouts.load(name)
    pts = np.random.default_rng(2).uniform(-10, 10, (40000, 2)).astype(np.float32)
    members = np.asarray(jax.jit(lambda s, p: s.members(layout, jnp.zeros(2), p))(sets, pts))
    assert members.any(axis=(1, 2)).all()
    one = np.asarray(sets.contains(layout, jnp.zeros(2), 1, 3, pts))
    np.testing.assert_array_equal(one, members[:, 1, 3])


@SHIPPED
def test_distance_to_boundary():
    sets = S.load()
    pts = np.array([[3.0, 3.0], [3.0, -3.0], [0.0, 0.0]], np.float32)
    d0 = np.asarray(sets.distance_to_boundary(0, pts))
    d1 = np.asarray(sets.distance_to_boundary(1, pts))
    assert d0[0] > 0.5 and d0[1] == 0 and d1[1] > 0.5 and d1[0] == 0  # above: only in M0; below: only in M1
    assert d0[2] > 0.5 and d1[2] > 0.5  # p* lies deep in the overlap


@SHIPPED
def test_bound_raster_matches_exact_membership_on_its_points():
    sets = S.load()
    layout = layouts.load("paper-4")
    bound = sets.bind(layout, jnp.zeros(2), resolution=0.05)
    axis = np.linspace(-10, 10, 401, dtype=np.float32)
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.choice(axis, 5000), rng.choice(axis, 5000)])  # raster points: exact
    np.testing.assert_array_equal(np.asarray(bound.members(pts)), np.asarray(sets.members(layout, jnp.zeros(2), pts)))
    for q, l in [(0, 0), (1, 3)]:
        np.testing.assert_array_equal(np.asarray(bound.contains(q, l, pts)),
                                      np.asarray(sets.contains(layout, jnp.zeros(2), q, l, pts)))
    with pytest.raises(ValueError, match="static"):
        sets.bind(layouts.load("moving"), jnp.zeros(2))
