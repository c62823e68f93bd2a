"""Eq. 5 at hand-computed points (per step, times dt)."""

import math

import numpy as np
import pytest

from multihyrl import layouts
from multihyrl.env import barrier, reward

CANON = layouts.load("canonical")  # obstacle (-2, 0), r = 0.5, p* = (0, 0)


def test_outside_barrier_band():
    # p = (3, 4), heading towards p*: e_p = 5, e_theta = 0, d = |(5, 4)| - 0.5 > 1 -> -dt * 5
    r = float(reward(CANON, (0, 0), np.array([3.0, 4.0]), math.atan2(-4, -3)))
    assert r == pytest.approx(-0.05 * 5.0, rel=1e-6)
    # heading pi/2 off: c2 |e_theta| min(e_p, c3) = (1/pi)(pi/2)(1) = 0.5
    r = float(reward(CANON, (0, 0), np.array([3.0, 4.0]), math.atan2(-4, -3) + math.pi / 2))
    assert r == pytest.approx(-0.05 * (5.0 + 0.5), rel=1e-5)


def test_inside_barrier_band():
    # p = (-2, 1): d = 0.5, e_p = sqrt(5), e_theta = 0 (heading towards p*)
    p = np.array([-2.0, 1.0])
    heading = math.atan2(-1.0, 2.0)
    b = (0.5 - 1.0) ** 2 * math.log(2 / (2 * 0.5))
    expected = -0.05 * (math.sqrt(5) + 5 * b)
    assert float(reward(CANON, (0, 0), p, heading)) == pytest.approx(expected, rel=1e-5)
    # near p*: e_p = 0.5 < c3 scales the heading term by 0.5
    p = np.array([0.5, 0.0])
    expected = -0.05 * (0.5 + (1 / math.pi) * (math.pi / 2) * 0.5)
    assert float(reward(CANON, (0, 0), p, math.pi + math.pi / 2)) == pytest.approx(expected, rel=1e-5)


def test_barrier_function():
    assert float(barrier(1.0)) == 0.0 and float(barrier(3.0)) == 0.0
    assert float(barrier(0.25)) == pytest.approx(0.75**2 * math.log(4.0), rel=1e-6)
    # inside an obstacle d is clamped to 1e-6
    assert float(barrier(-0.3)) == pytest.approx((1e-6 - 1) ** 2 * math.log(1e6), rel=1e-5)
    chi = np.linspace(1e-3, 0.999, 100)
    b = np.asarray(barrier(chi))
    assert np.all(np.diff(b) < 0) and np.all(b > 0)


def test_inside_obstacle_pays_clamped_barrier():
    r = float(reward(CANON, (0, 0), np.array([-2.0, 0.0]), 0.0))
    expected = -0.05 * (2.0 + (1 / math.pi) * 0.0 * 1 + 5 * (1e-6 - 1) ** 2 * math.log(1e6))
    assert r == pytest.approx(expected, rel=1e-5)
