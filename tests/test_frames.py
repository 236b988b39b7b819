"""quadlink.model.frames against rotation matrices built from first principles (not against
sitl_mock's frames, which must stay independent)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadlink.model import frames

T = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # ENU <-> NED (either way)
B = np.diag([1.0, -1.0, -1.0])  # FLU <-> FRD


def rot_of_quat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


ANGLES = [(0.0, 0.0, 0.0), (0.3, -0.2, 1.0), (-0.7, 0.5, -2.9), (0.1, 1.2, 3.0), (1.4, -0.1, -0.4)]


@pytest.mark.parametrize("eta", ANGLES)
def test_set_attitude_target_quaternion_rotates_ned_into_frd(eta: tuple[float, float, float]) -> None:
    r_enu_flu = frames.rot_of_euler(*eta)
    q = frames.q_ned_frd_of_euler_enu_flu(*eta)
    assert np.allclose(rot_of_quat(q), T @ r_enu_flu @ B, atol=1e-12)
    assert math.isclose(float(np.linalg.norm(q)), 1.0) and q[0] >= 0.0
    back = frames.euler_enu_flu_of_q_ned_frd(q)
    assert np.allclose(frames.rot_of_euler(*back), r_enu_flu, atol=1e-12)


def test_level_and_facing_east_is_yaw_90_in_ned() -> None:
    roll, pitch, yaw = frames.euler_enu_flu_to_ned_frd(0.0, 0.0, 0.0)
    assert (roll, pitch) == (0.0, -0.0) and math.isclose(yaw, math.pi / 2)
    # a roll to the right in FRD is a positive roll in FLU; nose up is -pitch in FLU
    assert frames.euler_ned_frd_to_enu_flu(0.2, 0.1, 0.0)[:2] == (0.2, -0.1)


def test_vectors() -> None:
    assert np.array_equal(frames.ned_to_enu(np.array([1.0, 2.0, 3.0])), [2.0, 1.0, -3.0])
    assert np.array_equal(frames.enu_to_ned(frames.ned_to_enu(np.array([1.0, 2.0, 3.0]))), [1.0, 2.0, 3.0])
    assert np.array_equal(frames.frd_to_flu(np.array([1.0, 2.0, 3.0])), [1.0, -2.0, -3.0])


def test_body_rates_to_euler_rates() -> None:
    # rotate about body z (FRD r > 0 is clockwise seen from above): ENU yaw decreases
    rates = frames.body_rates_frd_to_euler_rates_enu_flu(0.0, 0.0, np.array([0.0, 0.0, 0.5]))
    assert np.allclose(rates, [0.0, 0.0, -0.5])
    # and numerically: d/dt of the Euler angles of R(t) = R0 expm(w_flu t)
    eta = (0.3, -0.2, 1.0)
    w_frd = np.array([0.2, -0.4, 0.3])
    w_flu = B @ w_frd
    h = 1e-6
    skew = np.array([[0, -w_flu[2], w_flu[1]], [w_flu[2], 0, -w_flu[0]], [-w_flu[1], w_flu[0], 0]])
    r1 = frames.rot_of_euler(*eta) @ (np.eye(3) + skew * h)
    u, _, vt = np.linalg.svd(r1)
    r1 = u @ vt
    e1 = np.array([math.atan2(r1[2, 1], r1[2, 2]), -math.asin(r1[2, 0]), math.atan2(r1[1, 0], r1[0, 0])])
    expected = frames.body_rates_frd_to_euler_rates_enu_flu(0.3, -0.2, w_frd)
    assert np.allclose((e1 - np.array(eta)) / h, expected, atol=1e-4)


def test_geodetic_to_enu() -> None:
    """A small offset on WGS-84 (the sphere this used to be gave 1.11319 m north): GeographicLib
    `echo 47.397752 8.545604 490 | CartConvert -p 9 -l 47.397742 8.545594 488` prints
    0.754955177 1.111871533 1.999999858; tests/test_geodesy.py holds it at 1 km too."""
    origin = (47.397742, 8.545594, 488.0)
    east_north_up = frames.geodetic_to_enu(47.397742 + 1e-5, 8.545594 + 1e-5, 490.0, origin)
    assert east_north_up == pytest.approx([0.754955177, 1.111871533, 1.999999858], abs=1e-8)
