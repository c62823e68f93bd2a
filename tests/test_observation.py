"""The observation of Sec. 3.1: the image against a brute-force renderer, its axes, e_theta."""

import numpy as np
import pytest

from multihyrl import layouts
from multihyrl.config import PAPER
from multihyrl.env import error_vector, observe, render_image


def brute_force(layout, p, theta, config=PAPER):
    """Per pixel, per obstacle, in float64: 1 if p + Rot(theta)(x_j, y_i) is strictly inside.

    Returns the image and a mask of pixels within 1e-4 of a boundary (float32 rounding may
    decide those either way)."""
    g = np.asarray(config.pixel_coordinates, np.float64)
    bx, by = np.meshgrid(g, g)  # bx varies along columns, by along rows
    c, s = np.cos(theta), np.sin(theta)
    wx, wy = p[0] + c * bx - s * by, p[1] + s * bx + c * by
    image = np.zeros(bx.shape, bool)
    ambiguous = np.zeros(bx.shape, bool)
    for centre, r in zip(np.asarray(layout.centres, np.float64), np.asarray(layout.radii, np.float64)):
        d = np.hypot(wx - centre[0], wy - centre[1])
        image |= d < r
        ambiguous |= np.abs(d - r) < 1e-4
    return image.astype(np.uint8), ambiguous


@pytest.mark.parametrize("name", ["paper-8", "paper-10", "radii-varied", "canonical"])
def test_image_matches_brute_force(name):
    layout = layouts.load(name)
    rng = np.random.default_rng(1)
    centres = np.asarray(layout.centres)
    # poses near obstacles (and between close pairs, where two obstacles are in view)
    idx = rng.integers(0, len(centres), 300)
    p = centres[idx] + rng.uniform(-1.8, 1.8, size=(300, 2))
    theta = rng.uniform(-np.pi, np.pi, 300)
    images = np.asarray(render_image(layout, p, theta))
    assert images.shape == (300, 64, 64) and images.dtype == np.uint8
    lit = 0
    for k in range(300):
        ref, ambiguous = brute_force(layout, p[k], theta[k])
        assert np.array_equal(images[k][~ambiguous], ref[~ambiguous]), f"pose {k} differs"
        lit += ref.sum()
    assert lit > 0


@pytest.mark.parametrize("name", ["paper-8", "canonical"])
def test_batch_last_images_from_terms_equal_render_image(name):
    """The batch-last renderer (simulation, critical points, PPO) and PPO's per-epoch path,
    a gather of precomputed `image_terms` then the compare, draw exactly `render_image`'s images."""
    import jax.numpy as jnp

    from multihyrl.env import image_from_terms_batch_last, image_terms, render_image_batch_last

    layout = layouts.load(name)
    rng = np.random.default_rng(2)
    centres = np.asarray(layout.centres)
    p = (centres[rng.integers(0, len(centres), 200)] + rng.uniform(-1.8, 1.8, size=(200, 2))).astype(np.float32)
    theta = rng.uniform(-np.pi, np.pi, 200).astype(np.float32)
    ref = np.asarray(render_image(layout, p, theta))
    assert ref.sum() > 0
    batch_last = np.asarray(render_image_batch_last(layout, p, theta))
    np.testing.assert_array_equal(np.moveaxis(batch_last, -1, 0), ref)
    row_room, col_sq = image_terms(layout, p, theta)  # (k, 200, 64)
    idx = jnp.asarray(rng.permutation(200)[:64])
    gathered = np.asarray(image_from_terms_batch_last(row_room[:, idx], col_sq[:, idx]))
    np.testing.assert_array_equal(np.moveaxis(gathered, -1, 0), ref[np.asarray(idx)])


def test_two_obstacles_in_view_are_both_drawn():
    layout = layouts.load("paper-8")  # (2.1, 2.1) and (4.5, 0) are 3.19 apart: both fit in one image
    assert layout.max_visible == 2
    p, theta = np.array([3.3, 1.05]), float(np.arctan2(-2.1, 2.4) + np.pi / 4)
    ref, ambiguous = brute_force(layout, p, theta)
    image = np.asarray(render_image(layout, p, theta))
    assert np.array_equal(image[~ambiguous], ref[~ambiguous])
    from scipy import ndimage

    assert ndimage.label(ref)[1] == 2  # two separate blobs


def test_rotation_convention():
    layout = layouts.Layout(centres=[(0.7, 0.0)], radii=0.2, setpoint=(-5, 0))
    ahead = np.asarray(render_image(layout, np.zeros(2), 0.0))
    cols = np.flatnonzero(ahead.any(axis=0))
    rows = np.flatnonzero(ahead.any(axis=1))
    assert cols.min() > 32 and rows.min() < 32 < rows.max()  # forward columns, centred rows
    # the same obstacle seen with heading pi/2 lies on the vehicle's right (negative body y)
    right = np.asarray(render_image(layout, np.zeros(2), np.pi / 2))
    assert np.flatnonzero(right.any(axis=1)).max() < 32
    # heading -pi/2: on the left, rows of positive body y
    left = np.asarray(render_image(layout, np.zeros(2), -np.pi / 2))
    assert np.flatnonzero(left.any(axis=1)).min() > 32
    # turning the vehicle to face it again puts it dead ahead
    layout_up = layouts.Layout(centres=[(0.0, 0.7)], radii=0.2, setpoint=(0, -5))
    np.testing.assert_array_equal(np.asarray(render_image(layout_up, np.zeros(2), np.pi / 2)), ahead)


def test_pixel_is_strictly_inside():
    # an obstacle whose boundary passes exactly through the pixel at body (1, 0)
    layout = layouts.Layout(centres=[(1.5, 0.0)], radii=0.5, setpoint=(-5, 0))
    image = np.asarray(render_image(layout, np.zeros(2), 0.0))
    assert image.sum() == 0


def test_error_vector_and_wrapping():
    v = np.asarray(error_vector((0.0, 0.0), np.array([3.0, 4.0]), np.arctan2(-4, -3)))
    np.testing.assert_allclose(v, [5.0, 0.0], atol=1e-6)
    # direction to p* is pi; heading -pi + 0.1 gives 2 pi - 0.1, wrapped to -0.1
    v = np.asarray(error_vector((0.0, 0.0), np.array([1.0, 0.0]), -np.pi + 0.1))
    assert v[1] == pytest.approx(-0.1, abs=1e-5)
    v = np.asarray(error_vector((0.0, 0.0), np.array([1.0, 0.0]), np.pi - 0.1))
    assert v[1] == pytest.approx(0.1, abs=1e-5)
    rng = np.random.default_rng(0)
    vs = np.asarray(error_vector((0.0, 0.0), rng.normal(size=(1000, 2)), rng.uniform(-10, 10, 1000)))
    assert vs.dtype == np.float32 and np.all(vs[:, 1] >= -np.pi) and np.all(vs[:, 1] < np.pi)


def test_observe_shapes_and_types():
    layout = layouts.load("paper-4")
    vector, image = observe(layout, (0.0, 0.0), np.array([-1.5, -1.5]), 0.3)
    assert vector.shape == (2,) and vector.dtype == np.float32
    assert image.shape == (64, 64) and image.dtype == np.uint8
    assert set(np.unique(np.asarray(image))) <= {0, 1}
