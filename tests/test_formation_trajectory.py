"""Formation geometry (Eq. 65-66) and references (Eq. 64 and more) with their derivatives."""

import numpy as np
import pytest

from quadlink.model.formation import RotatingPolygon, StaticOffsets, slot_positions
from quadlink.model.trajectory import Circle, Figure8, Line, Waypoints


def test_hexagon_is_eq65() -> None:
    d, _ = RotatingPolygon().offsets(np.array([0.0, 7.0]))
    for i in range(6):
        a = 0.1 * 7.0 + (i + 1) * np.pi / 3
        assert d[1, i] == pytest.approx([6 * np.sin(a), 6 * np.cos(a), 0.0])


def test_initial_positions_are_eq66() -> None:
    slots = slot_positions(RotatingPolygon(), np.zeros(3), 0.0)

    def s(a: float) -> float:
        return 6 * np.sin(a)

    expected = [
        [s(np.pi / 3), 3, 0],
        [s(2 * np.pi / 3), -3, 0],
        [0, -6, 0],
        [s(4 * np.pi / 3), -3, 0],
        [s(5 * np.pi / 3), 3, 0],
        [0, 6, 0],
    ]
    assert slots == pytest.approx(np.array(expected), abs=1e-12)


def test_slots_turn_with_the_leader_yaw() -> None:
    slots = slot_positions(StaticOffsets(((2.0, 0.0, 0.0),)), np.array([1.0, 1.0, 0.0]), np.pi / 2)
    assert slots[0] == pytest.approx([1.0, 3.0, 0.0])


def _check_derivatives(ref) -> None:
    t = np.linspace(0.5, 20.0, 400)
    h = 1e-5
    r, rp, rm = ref(t), ref(t + h), ref(t - h)
    assert r.vel == pytest.approx((rp.pos - rm.pos) / (2 * h), abs=1e-5)
    assert r.acc == pytest.approx((rp.vel - rm.vel) / (2 * h), abs=1e-4)


@pytest.mark.parametrize(
    "ref", [Line(), Circle(), Figure8(), Waypoints(((0, 0, 0), (1, 2, 3), (4, 0, 2)), (1.0, 6.0, 15.0))]
)
def test_reference_derivatives(ref) -> None:
    _check_derivatives(ref)


def test_paper_reference_eq64() -> None:
    r = Line()(np.array([0.0, 50.0]))
    assert r.pos[1] == pytest.approx([0.0, 0.0, 5.0])
    assert r.vel[0] == pytest.approx([0.0, 0.0, 0.1])
    assert r.yaw == pytest.approx([0.0, 0.0])


def test_waypoints_rest_at_each_point() -> None:
    w = Waypoints(((0, 0, 0), (1, 2, 3)), (2.0, 4.0))
    r = w(np.array([0.0, 2.0, 3.0, 4.0, 9.0]))
    assert r.pos[0] == pytest.approx([0, 0, 0]) and r.pos[-1] == pytest.approx([1, 2, 3])
    assert r.pos[2] == pytest.approx([0.5, 1.0, 1.5])
    assert r.vel[[0, 1, 3, 4]] == pytest.approx(np.zeros((4, 3)))
