"""The mission as flown (quadlink.model.mission, quadlink.fly.plan): joins and headings within
their bounds, and the plan built from where the vehicles stand."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from quadlink.config.scenario import load_scenario
from quadlink.fly.control import Kinematics
from quadlink.fly.plan import plan_mission
from quadlink.fly.verdict import ToleranceWatch, failure_line, oscillating, phases
from quadlink.model.formation import offsets_in_world
from quadlink.model.mission import Heading, Join, MissionReference, plan_join, travel_time
from tests.flyhelp import formation_config

T = np.linspace(0.0, 30.0, 30001)


@pytest.mark.parametrize("dist", [0.3, 2.0, 8.5])
def test_a_join_keeps_within_its_speed_and_acceleration(dist: float) -> None:
    off = dist * np.array([0.6, 0.8, 0.0])
    j = plan_join(off, speed_max=1.0, accel_max=0.5, min_m=0.1)
    pos, vel = j.at(T)
    assert np.allclose(pos[0], off) and np.allclose(pos[j.duration_s < T], 0.0)
    acc = np.gradient(vel[:, 0], T)
    speed = np.linalg.norm(vel, axis=1)
    assert speed.max() <= 1.0 + 1e-6 and np.abs(np.gradient(speed, T)).max() <= 0.5 + 1e-3
    assert np.abs(acc).max() <= 0.5 + 1e-3
    # and it is the shortest such quintic: one bound is met with equality
    assert max(speed.max() / 1.0, np.abs(np.gradient(speed, T)).max() / 0.5) == pytest.approx(1.0, rel=2e-3)
    assert j.duration_s == pytest.approx(travel_time(float(np.linalg.norm(off)), 1.0, 0.5))


def test_no_join_below_its_minimum() -> None:
    assert plan_join(np.array([0.05, 0.0, 0.0]), 1.0, 0.5, 0.1) == Join()
    assert plan_join(np.array([math.nan, 0.0, 0.0]), 1.0, 0.5, 0.1) == Join()


def test_a_heading_turns_the_short_way_within_its_rate() -> None:
    h = Heading(math.radians(170.0), math.radians(-170.0), math.radians(15.0))
    yaw, rate = h.at(T)
    assert h.turn_rad == pytest.approx(math.radians(20.0))
    assert np.abs(rate).max() <= math.radians(15.0) + 1e-9
    assert yaw[-1] == pytest.approx(math.radians(190.0))
    held_yaw, held_rate = Heading(1.0).at(T)
    assert np.all(held_yaw == 1.0) and np.all(held_rate == 0.0)


def _still(pos: np.ndarray, yaw: float = 0.0) -> Kinematics:
    return Kinematics(0.0, np.asarray(pos, dtype=np.float64), np.zeros(3), yaw, 0.0, np.zeros(3))


def test_the_plan_holds_the_leaders_heading_and_joins_from_where_they_stand(tmp_path: Path) -> None:
    """A leader facing north (SITL's boot heading), a reference without a yaw: the slots turn
    with the leader, and a follower standing on its yaw-0 slot joins its north slot."""
    cfg = formation_config(
        tmp_path,
        reference={"kind": "line", "velocity_enu_m_s": [0, 0, 0.0]},
        formation={"kind": "rotating_polygon", "count": 6, "radius_m": 6, "rate_rad_s": 0.0},
    )
    s = load_scenario(cfg)
    assert not s.reference_yaw_given
    north = math.pi / 2
    d, _ = s.formation.offsets(np.array([0.0]))
    yaw0_slot = d[0, 0]  # follower1 stands where a yaw-0 formation would want it
    followers = [_still(yaw0_slot), *(_still(offsets_in_world(d[0, i], north)) for i in range(1, 6))]
    plan = plan_mission(s, np.zeros(3), north, _still(np.zeros(3), north), followers)
    ref = plan.reference(np.array([0.0, 50.0]))
    assert np.allclose(ref.yaw, north) and np.allclose(ref.yaw_rate, 0.0)
    j = plan.follower_join(0)
    expected = yaw0_slot - offsets_in_world(yaw0_slot, north)
    assert np.allclose(j.offset_enu_m, expected) and j.duration_s > 5.0
    assert all(plan.follower_join(i).duration_s == 0.0 for i in range(1, 6))
    assert plan.join_s == j.duration_s


def test_a_moving_slot_is_joined_from_rest(tmp_path: Path) -> None:
    """The rotating hexagon's slots move at radius x rate from t = 0: a follower at rest on
    its slot starts with that speed as its join rate, not as a step in its error's rate."""
    s = load_scenario(formation_config(tmp_path))  # 6 m at 0.1 rad/s: 0.6 m/s
    d, dd = s.formation.offsets(np.array([0.0]))
    followers = [_still(d[0, i]) for i in range(6)]
    plan = plan_mission(s, np.zeros(3), 0.0, _still(np.zeros(3)), followers)
    for i in range(6):
        j = plan.follower_join(i)
        assert np.allclose(j.rate_enu_m_s, -dd[0, i]) and np.allclose(j.offset_enu_m, 0.0, atol=1e-12)
        off, rate = j.at(np.array([0.0, j.duration_s]))
        assert np.allclose(rate[0], -dd[0, i]) and np.allclose(off[1], 0.0) and np.allclose(rate[1], 0.0)
        _, rate = j.at(T)
        accel = np.gradient(rate, T, axis=0)
        assert np.linalg.norm(accel, axis=1).max() <= s.flight.join_accel_m_s2 * 1.01


def test_a_configured_yaw_is_turned_to_from_the_leaders_heading(tmp_path: Path) -> None:
    s = load_scenario(formation_config(tmp_path))  # yaw_deg: 0
    plan = plan_mission(s, np.zeros(3), math.pi / 2)
    yaw, rate = plan.reference.heading.at(np.array([0.0, 100.0])) if plan.reference.heading else (None, None)
    assert yaw is not None and yaw[0] == pytest.approx(math.pi / 2) and yaw[1] == pytest.approx(0.0)
    assert np.abs(rate).max() <= math.radians(s.flight.yaw_rate_deg_s) + 1e-9
    # already facing it: the configured reference is flown as it is
    assert plan_mission(s, np.zeros(3), math.radians(0.2)).reference.heading is None
    assert isinstance(plan.reference, MissionReference)


def test_the_tolerance_watch_reports_an_excursion_once_after_its_time() -> None:
    w = ToleranceWatch(0.5, 3.0)
    said = [w.update(0.02 * i, 0.7) for i in range(300)]
    hits = [i for i, x in enumerate(said) if x]
    assert len(hits) == 1 and hits[0] == 150 and "0.70 m above 0.5 m" in str(said[hits[0]])
    assert w.update(6.1, 0.1) is None and w.update(6.2, 0.9) is None  # a new excursion starts over
    assert (
        failure_line([("follower1", str(said[150])), ("leader", "lost: x")]) == "out of tolerance: follower1"
    )


def test_oscillation_is_time_at_the_tilt_limit_outside_the_join_and_the_gusts() -> None:
    t = np.arange(0.0, 40.0, 0.02)
    flags = np.zeros(t.size)
    flags[(t > 20.0) & (t < 22.0)] = 1.0  # a gust answered at the limit
    flags[t < 6.0] = 1.0  # the join
    err = np.zeros((t.size, 3))
    p = phases(t, err, t, np.full(t.size, 0.1), flags, 5.0, [(19.9, 23.0)])
    assert p.tilt_limit_share == pytest.approx(1.0 / (35.0 - 3.1) * 1.0, abs=0.01)
    assert oscillating(p, 0.05) is None
    flags[(t > 30.0) & (t < 35.0)] = 1.0  # a limit cycle, 5 s of the steady phase
    p = phases(t, err, t, np.full(t.size, 0.1), flags, 5.0, [(19.9, 23.0)])
    assert oscillating(p, 0.05) is not None and p.tilt_limit_share > 0.1
