"""Eq. 4 under a zero-order hold: closed form, fine-step Euler, clipping, batching."""

import numpy as np
import pytest

from multihyrl.env import integrate, wrap_angle


def closed_form(p, theta, u_v, u_r, t):
    """Textbook arc: omega = -u_r, p(t) = p + (u_v / omega)(sin(th + w t) - sin th, cos th - cos(th + w t))."""
    w = -u_r
    if w == 0:
        return p + u_v * t * np.array([np.cos(theta), np.sin(theta)]), theta
    return p + (u_v / w) * np.array([np.sin(theta + w * t) - np.sin(theta),
                                     np.cos(theta) - np.cos(theta + w * t)]), theta + w * t


def euler(p, theta, u_v, u_r, t, n=20000):
    h = t / n
    for _ in range(n):
        p = p + h * u_v * np.array([np.cos(theta), np.sin(theta)])
        theta = theta - h * u_r
    return p, theta


@pytest.mark.parametrize("u_v,u_r", [(1.0, 0.0), (1.0, 1.0), (-0.5, -1.0), (0.3, 0.7), (0.0, 1.0), (1.0, 1e-7)])
def test_matches_closed_form_and_euler(u_v, u_r):
    p0, th0 = np.array([0.3, -1.2]), 2.5
    for dt in (0.05, 0.7):
        p, th = integrate(p0, th0, np.array([u_v, u_r]), dt)
        p_ref, th_ref = closed_form(p0, th0, u_v, u_r, dt)
        np.testing.assert_allclose(np.asarray(p), p_ref, atol=2e-6)
        assert abs(float(wrap_angle(float(th) - th_ref))) < 2e-6
        p_eu, _ = euler(p0, th0, u_v, u_r, dt)
        np.testing.assert_allclose(np.asarray(p), p_eu, atol=1e-4)


def test_positive_u_r_turns_clockwise():
    _, th = integrate(np.zeros(2), 0.0, np.array([1.0, 1.0]), 0.1)
    assert float(th) == pytest.approx(-0.1, abs=1e-6)


def test_actions_are_clipped():
    a = integrate(np.zeros(2), 0.3, np.array([3.0, -7.0]), 0.05)
    b = integrate(np.zeros(2), 0.3, np.array([1.0, -1.0]), 0.05)
    np.testing.assert_array_equal(np.asarray(a[0]), np.asarray(b[0]))
    assert float(a[1]) == float(b[1])


def test_batches_over_leading_axes():
    rng = np.random.default_rng(0)
    p, th, a = rng.normal(size=(3, 4, 2)), rng.normal(size=(3, 4)), rng.uniform(-1, 1, size=(3, 4, 2))
    pb, thb = integrate(p, th, a, 0.05)
    assert pb.shape == (3, 4, 2) and thb.shape == (3, 4)
    p1, th1 = integrate(p[2, 1], th[2, 1], a[2, 1], 0.05)
    np.testing.assert_allclose(np.asarray(pb[2, 1]), np.asarray(p1), atol=1e-7)


def test_wrap_angle_range():
    x = np.linspace(-20, 20, 1001)
    w = np.asarray(wrap_angle(x))
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(x), atol=1e-5)


def test_min_turn_speed_freezes_the_heading_only_below_it():
    import jax.numpy as jnp

    from multihyrl.env.dynamics import integrate

    slow, fast = jnp.array([0.03, 1.0]), jnp.array([0.5, 1.0])
    p, th = integrate(jnp.zeros(2), 0.0, slow, 0.05, min_turn_speed=0.05)
    assert float(th) == 0.0 and abs(float(p[0]) - 0.03 * 0.05) < 1e-7 and float(p[1]) == 0.0
    assert float(integrate(jnp.zeros(2), 0.0, fast, 0.05, min_turn_speed=0.05)[1]) < -0.04  # turns above it
    assert float(integrate(jnp.zeros(2), 0.0, slow, 0.05)[1]) < -0.04  # default: eq. 4, turns at any speed
