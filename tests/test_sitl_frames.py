"""sitl_mock's own frame conversions, against the MAVLink definitions."""

import math

import numpy as np
import pytest

from sitl_mock import frames as f


def test_positions_swap_and_flip() -> None:
    assert f.vec_enu_to_ned(np.array([1.0, 2.0, 3.0])) == pytest.approx([2.0, 1.0, -3.0])
    assert f.vec_ned_to_enu(f.vec_enu_to_ned(np.array([1.0, 2.0, 3.0]))) == pytest.approx([1.0, 2.0, 3.0])


def test_yaw_east_in_enu_is_ninety_degrees_in_ned() -> None:
    # Facing east: ENU yaw 0, NED yaw +90 degrees (clockwise from north).
    assert f.euler_enu_flu_to_ned_frd(0.0, 0.0, 0.0) == pytest.approx((0.0, 0.0, math.pi / 2))
    # Facing north: ENU yaw 90, NED yaw 0.
    assert f.euler_enu_flu_to_ned_frd(0.0, 0.0, math.pi / 2) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_roll_keeps_sign_pitch_flips() -> None:
    # Facing north, right side down (NED roll +10 deg) is FLU roll +10 deg; nose down is NED
    # pitch negative and FLU pitch positive (rotation about y-left).
    r, p, y = f.euler_ned_frd_to_enu_flu(math.radians(10), 0.0, 0.0)
    assert (r, p, y) == pytest.approx((math.radians(10), 0.0, math.pi / 2))
    r, p, y = f.euler_ned_frd_to_enu_flu(0.0, math.radians(-10), 0.0)
    assert (r, p) == pytest.approx((0.0, math.radians(10)))


def test_quaternion_round_trip_and_mavlink_identity() -> None:
    rng = np.random.default_rng(5)
    for _ in range(200):
        e = (rng.uniform(-1.5, 1.5), rng.uniform(-1.4, 1.4), rng.uniform(-3.1, 3.1))
        r = f.rot_zyx(*e)
        assert f.rot_of_quat(f.quat_of(r)) == pytest.approx(r, abs=1e-12)
        assert f.euler_of(r) == pytest.approx(e, abs=1e-9)
    # Level, facing north: the NED->FRD quaternion is the identity.
    assert f.quat_of(f.rot_zyx(0.0, 0.0, 0.0)) == pytest.approx((1.0, 0.0, 0.0, 0.0))


def test_body_rates_invert_eq5() -> None:
    roll, pitch = 0.3, -0.2
    w = np.array([0.1, -0.4, 0.7])
    sr, cr, tp, cp = math.sin(roll), math.cos(roll), math.tan(pitch), math.cos(pitch)
    eq5 = np.array([[1, sr * tp, cr * tp], [0, cr, -sr], [0, sr / cp, cr / cp]])
    assert f.body_rates_flu(roll, pitch, eq5 @ w) == pytest.approx(w)


def test_closed_form_euler_map_equals_the_matrices() -> None:
    rng = np.random.default_rng(6)
    for _ in range(300):
        e = (rng.uniform(-1.5, 1.5), rng.uniform(-1.4, 1.4), rng.uniform(-3.1, 3.1))
        a = np.array(f.euler_enu_flu_to_ned_frd(*e))
        b = np.array(f.euler_via_matrices(*e))
        d = (a - b + np.pi) % (2 * np.pi) - np.pi
        assert d == pytest.approx(np.zeros(3), abs=1e-9)
        assert f.quat_of_euler(*e) == pytest.approx(f.quat_of(f.rot_zyx(*e)), abs=1e-12)
