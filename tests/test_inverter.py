"""Inverter (Eq. 10-11) and the flyable-set projection in front of it."""

import numpy as np
import pytest

from quadlink.control.inverter import (
    THRUST_LIMITED,
    TILT_LIMITED,
    invert,
    limit_thrust_vector,
    thrust_vector,
)

DEG = np.pi / 180


def _lim(v: list[float], tilt_deg: float, u_min: float = 0.0, u_max: float = 100.0):
    out, flags = limit_thrust_vector(np.array([v], dtype=float), tilt_deg * DEG, u_min, u_max)
    return out[0], int(flags[0])


def test_eq10_and_eq11_are_inverse() -> None:
    rng = np.random.default_rng(1)
    eta = np.column_stack([rng.uniform(-1.3, 1.3, 200), rng.uniform(-1.3, 1.3, 200), rng.uniform(-3, 3, 200)])
    u = rng.uniform(0.5, 20.0, 200)
    back, u_back = invert(thrust_vector(eta, u), eta[:, 2])
    assert back == pytest.approx(eta, abs=1e-9)
    assert u_back == pytest.approx(u, rel=1e-12)


def test_inverter_matches_eq11_by_hand() -> None:
    # v = (1, 2, 6), psi_d = 0: u = sqrt(41); phi = asin(-2/u); theta = atan(1/6)
    eta, u = invert(np.array([[1.0, 2.0, 6.0]]), np.zeros(1))
    assert u[0] == pytest.approx(np.sqrt(41.0))
    assert eta[0, 0] == pytest.approx(np.arcsin(-2.0 / np.sqrt(41.0)))
    assert eta[0, 1] == pytest.approx(np.arctan(1.0 / 6.0))


def test_inside_the_set_nothing_changes() -> None:
    v, flags = _lim([1.0, -1.0, 6.0], 45, 1.0, 20.0)
    assert v == pytest.approx([1.0, -1.0, 6.0])
    assert flags == 0


def test_projection_onto_cone_keeps_more_than_clamping_vertical_first() -> None:
    v, flags = _lim([10.0, 0.0, 5.0], 45)
    # Nearest point of the 45-degree cone: p = (10 + 5) / sqrt 2, at (p/sqrt2, p/sqrt2).
    assert v == pytest.approx([7.5, 0.0, 7.5])
    assert flags == TILT_LIMITED
    vertical_first = np.array([5.0, 0.0, 5.0])  # keep v_z = 5, cut the horizontal to 5
    demand = np.array([10.0, 0.0, 5.0])
    assert np.linalg.norm(demand - v) < np.linalg.norm(demand - vertical_first)


def test_thrust_pointing_down_goes_to_the_apex_then_the_floor() -> None:
    v, flags = _lim([1.0, 0.0, -5.0], 45, u_min=2.0)
    assert v == pytest.approx([0.0, 0.0, 2.0])
    assert flags == TILT_LIMITED | THRUST_LIMITED


def test_ninety_degrees_is_the_half_space() -> None:
    v, _flags = _lim([1.0, 0.0, -1.0], 90)
    assert v == pytest.approx([1.0, 0.0, 0.0], abs=1e-12)
    eta, _ = invert(v[None, :], np.zeros(1))
    assert eta[0, 1] == pytest.approx(np.pi / 2)


def test_thrust_ceiling_scales_the_vector() -> None:
    v, flags = _lim([0.0, 3.0, 40.0], 60, u_max=20.0)
    assert np.linalg.norm(v) == pytest.approx(20.0)
    assert v[1] / v[2] == pytest.approx(3.0 / 40.0)
    assert flags == THRUST_LIMITED


def test_floor_keeps_the_horizontal_demand() -> None:
    # A nearly zero v points anywhere; scaling it up would command a wild tilt.
    v, flags = _lim([0.1, 0.0, 0.01], 90, u_min=1.0)
    assert v == pytest.approx([0.1, 0.0, np.sqrt(1.0 - 0.01)])
    assert flags == THRUST_LIMITED
