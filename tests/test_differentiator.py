"""Tracking differentiator, Eq. (12)-(14)."""

import numpy as np
import pytest

from quadlink.control.differentiator import TrackingDifferentiator, td_step, wrap_pi


def test_two_steps_by_hand() -> None:
    x1 = np.zeros((1, 3))
    x2 = np.zeros((1, 3))
    target = np.array([[1.0, 0.0, 0.0]])
    a = td_step(x1, x2, target, 10.0, 0.01)
    # sign(0 - 1 + 0) = -1 -> x2' = +10; Euler: x1 = 0, x2 = 0.1
    assert a[0, 0] == 10.0
    assert (x1[0, 0], x2[0, 0]) == pytest.approx((0.0, 0.1))
    td_step(x1, x2, target, 10.0, 0.01)
    # sign(0 - 1 + 0.1*0.1/20) = -1 -> x1 = 0.001, x2 = 0.2
    assert (x1[0, 0], x2[0, 0]) == pytest.approx((0.001, 0.2))


def test_tracks_a_ramp_and_its_slope() -> None:
    td = TrackingDifferentiator(r=10.0)
    dt = 1e-3
    for k in range(3001):
        t = k * dt
        x1, x2 = td.update(t, np.array([0.5 * t, -0.2 * t, 0.0]))
    # On a ramp of slope v, Eq. (12)'s switching curve settles where x1 - target = -v|v|/2r.
    assert x1[0] == pytest.approx([1.5 - 0.25 / 20, -0.6 + 0.04 / 20, 0.0], abs=1e-3)
    assert x2[0] == pytest.approx([0.5, -0.2, 0.0], abs=0.02)


def test_wraps_the_short_way_round() -> None:
    x1 = np.array([[0.0, 0.0, 3.1]])
    x2 = np.zeros((1, 3))
    a = td_step(x1, x2, np.array([[0.0, 0.0, -3.1]]), 5.0, 0.01)
    # The short way from 3.1 to -3.1 is up through pi: accelerate positive.
    assert a[0, 2] == 5.0
    assert wrap_pi(np.array([3 * np.pi]))[0] == pytest.approx(-np.pi)


def test_r_must_be_positive() -> None:
    with pytest.raises(ValueError):
        TrackingDifferentiator(r=0.0)
