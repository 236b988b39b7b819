"""The failsafes' decisions as tables, without sockets (quadlink.fly.failsafe): each row a
snapshot of a vehicle (and of the fleet) and the actions the flight must take, in their order.
The rules are the ones ``quadlink fly`` flies (tests/test_fly.py and tests/test_fly_faults.py
fly the same rules over real sockets)."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from quadlink.fly import failsafe
from quadlink.fly.failsafe import (
    ASK_HEARTBEAT,
    HOLD,
    HOLD_THEN_LAND,
    LAND,
    REBASE_CLOCK,
    RESUME,
    Bounds,
    Do,
    FleetView,
    Landing,
    Mark,
    Note,
    Rules,
    VehicleView,
    WatchSchedule,
)
from quadlink.fly.states import FLYING, HOLDING, LANDED, LANDING, LOST, RELEASED, WAITING
from quadlink.fly.verdict import ToleranceWatch

RULES = Rules(
    telemetry_timeout_s=0.5,
    wall_loss_s=1.0,
    hold_s=3.0,
    leader_lost="hold_then_land",
    bounds=Bounds(error_m=10.0, speed_m_s=15.0, altitude_m=30.0),
    min_separation_m=1.0,
    geofence=((-30.0, -30.0, -1.0), (30.0, 30.0, 30.0)),
)
NOW = 10.0
WALL = 500.0  # the loop's wall clock at the decision


def vehicle(i: int = 2, state: str = FLYING, at: Any = (0.0, 0.0, 5.0), **kw: Any) -> VehicleView:
    """follower{i} (the leader for i = 0), flying in OFFBOARD, last ticked and heard at NOW."""
    fields: dict[str, Any] = {
        "is_leader": i == 0,
        "kin_t": NOW,
        "pos": np.array(at, dtype=np.float64),
        "vel": np.zeros(3),
        "newest_t": NOW,
        "in_offboard": True,
        "offboard_seen": True,
        "mode_name": "OFFBOARD",
    }
    fields.update(kw)
    return VehicleView(i, "leader" if i == 0 else f"follower{i}", state, **fields)


def fleet(**kw: Any) -> FleetView:
    return FleetView(**{"now": NOW, "wall": WALL, **kw})


def lost(i: int = 2, **kw: Any) -> VehicleView:
    """Lost at 9.3 s of mission time, its telemetry back (fresh) at NOW."""
    return vehicle(i, LOST, lost_at_s=9.3, **kw)


# ---------------------------------------------------------------------- the link
LINK = [
    ("fresh telemetry: nothing", vehicle(), fleet(), []),
    (
        "no telemetry past the timeout: lost, no more setpoints",
        vehicle(kin_t=9.4, newest_t=9.4),
        fleet(),
        [
            Mark(2, "state", LOST),
            Mark(2, "lost_at_s", NOW),
            Note(2, "lost: no telemetry for 0.60 s: no more setpoints"),
        ],
    ),
    ("exactly the timeout: not yet lost", vehicle(kin_t=9.5, newest_t=9.5), fleet(), []),
    (
        "the newest telemetry counts, ticked on or not (a follower waiting for the leader)",
        vehicle(kin_t=9.0, newest_t=9.9),
        fleet(),
        [],
    ),
    (
        "the whole fleet silent on the loop's own clock past WALL_LOSS_S (the vehicles' clocks "
        "stopped with it): lost, aged by the silence",
        vehicle(),
        fleet(silent_s=1.2),
        [
            Mark(2, "state", LOST),
            Mark(2, "lost_at_s", NOW),
            Note(2, "lost: no telemetry for 1.20 s: no more setpoints"),
        ],
    ),
    ("the fleet silent for less than WALL_LOSS_S: nothing", vehicle(), fleet(silent_s=0.8), []),
    ("lost and still silent: nothing more", vehicle(state=LOST, kin_t=9.0, newest_t=9.0), fleet(), []),
    ("landed: never judged", vehicle(state=LANDED, kin_t=1.0, newest_t=1.0), fleet(), []),
    ("never ticked: never judged", vehicle(kin_t=None, pos=None, vel=None, newest_t=None), fleet(), []),
    (
        "back: first look asks for a heartbeat now, and waits for one sent after",
        lost(heartbeat_wall=WALL - 1.0),
        fleet(),
        [Mark(2, "back_wall", WALL), Do(2, ASK_HEARTBEAT)],
    ),
    (
        "back: no heartbeat since it came back: wait",
        lost(back_wall=WALL - 0.1, heartbeat_wall=WALL - 0.2),
        fleet(),
        [],
    ),
    (
        "back in OFFBOARD, the leader fine: resumed, integrators reset",
        lost(back_wall=WALL - 0.1, heartbeat_wall=WALL - 0.05),
        fleet(),
        [
            Mark(2, "back_wall", None),
            Do(2, RESUME),
            Note(2, "link back after 0.7 s, still in OFFBOARD: resumed (integrators reset)"),
        ],
    ),
    (
        "back, its own failsafe took it: released (still ours to land at the end)",
        lost(back_wall=WALL - 0.1, heartbeat_wall=WALL - 0.05, in_offboard=False, mode_name="AUTO.LOITER"),
        fleet(),
        [
            Mark(2, "back_wall", None),
            Mark(2, "state", RELEASED),
            Note(2, "link back after 0.7 s, in AUTO.LOITER: released"),
        ],
    ),
    (
        "the leader back, out of offboard: told to land",
        lost(0, back_wall=WALL - 0.1, heartbeat_wall=WALL - 0.05, in_offboard=False, mode_name="AUTO.LOITER"),
        fleet(),
        [
            Mark(0, "back_wall", None),
            Do(0, LAND),
            Note(0, "link back after 0.7 s, in AUTO.LOITER: released, told to land"),
        ],
    ),
    (
        "a follower back in OFFBOARD while the leader is lost: told to land, not resumed",
        lost(back_wall=WALL - 0.1, heartbeat_wall=WALL - 0.05),
        fleet(leader_lost_at=9.0),
        [
            Mark(2, "back_wall", None),
            Do(2, LAND),
            Note(2, "link back after 0.7 s, in OFFBOARD: released, told to land"),
        ],
    ),
    (
        "back in OFFBOARD after the mission was ended by a failsafe: released, not resumed",
        lost(back_wall=WALL - 0.1, heartbeat_wall=WALL - 0.05),
        fleet(ending=True),
        [
            Mark(2, "back_wall", None),
            Mark(2, "state", RELEASED),
            Note(2, "link back after 0.7 s, in OFFBOARD: released"),
        ],
    ),
    (
        "back, a pilot's: left alone",
        lost(back_wall=WALL - 0.1, heartbeat_wall=WALL - 0.05, taken_over=True, mode_name="POSCTL"),
        fleet(),
        [
            Mark(2, "back_wall", None),
            Mark(2, "state", RELEASED),
            Note(2, "link back after 0.7 s, in POSCTL: a pilot's, left alone"),
        ],
    ),
]


@pytest.mark.parametrize(("v", "f", "expected"), [r[1:] for r in LINK], ids=[r[0] for r in LINK])
def test_link(v: VehicleView, f: FleetView, expected: list[Any]) -> None:
    assert failsafe.link(v, f, RULES) == expected


# ---------------------------------------------------------------------- trust and reboots
REFUSED = "refused LOCAL_POSITION_NED: not finite"
TALKER = "a second talker uses system 6 component 1"
TRUST = [
    ("nothing noticed: nothing", vehicle(), []),
    (
        "what the session noticed becomes events, a refused packet alone failing nothing",
        vehicle(alerts=(REFUSED, TALKER)),
        [Note(2, REFUSED, fails=False), Note(2, TALKER)],
    ),
    (
        "a new position timeline: the clock offset rebased",
        vehicle(position_reboots=1, positions_since_reboot=3),
        [Mark(2, "rebased", 1), Do(2, REBASE_CLOCK)],
    ),
    ("a new timeline without a position on it yet: not yet", vehicle(position_reboots=1), []),
    (
        "a timeline already rebased for: nothing",
        vehicle(position_reboots=1, positions_since_reboot=3, rebased=1),
        [],
    ),
    (
        "rebooted mid-mission: released, told to land",
        vehicle(rebooted=True),
        [
            Mark(2, "reboot_handled", True),
            Note(2, "rebooted mid-mission (was flying): released, told to land"),
            Do(2, LAND),
        ],
    ),
    ("a reboot already acted on: nothing", vehicle(rebooted=True, reboot_handled=True), []),
    (
        "a pilot's vehicle rebooted: reported, left alone",
        vehicle(state=RELEASED, rebooted=True, taken_over=True),
        [Mark(2, "reboot_handled", True), Note(2, "rebooted mid-mission (a pilot's, released): left alone")],
    ),
    (
        "rebooted while landing: not told again",
        vehicle(state=LANDING, rebooted=True),
        [Mark(2, "reboot_handled", True)],
    ),
]


@pytest.mark.parametrize(("v", "expected"), [r[1:] for r in TRUST], ids=[r[0] for r in TRUST])
def test_trust(v: VehicleView, expected: list[Any]) -> None:
    assert failsafe.trust(v) == expected


# ---------------------------------------------------------------------- mode taken over
MODE = [
    ("flying in OFFBOARD, seen: nothing", vehicle(), []),
    (
        "the first heartbeat in OFFBOARD after the switch",
        vehicle(offboard_seen=False),
        [Mark(2, "offboard_seen", True)],
    ),
    (
        "seen in OFFBOARD, then out of it: released, not fought",
        vehicle(in_offboard=False, left_offboard=True, mode_name="AUTO.LOITER"),
        [
            Mark(2, "state", RELEASED),
            Mark(2, "taken_over", True),
            Note(2, "left offboard (now AUTO.LOITER): released, not fought"),
        ],
    ),
    (
        "out of OFFBOARD before a heartbeat ever showed the switch: not a take-over",
        vehicle(in_offboard=False, left_offboard=True, offboard_seen=False),
        [],
    ),
    (
        "held by us, out of OFFBOARD: nothing",
        vehicle(state=HOLDING, in_offboard=False, left_offboard=True),
        [],
    ),
]


@pytest.mark.parametrize(("v", "expected"), [r[1:] for r in MODE], ids=[r[0] for r in MODE])
def test_mode(v: VehicleView, expected: list[Any]) -> None:
    assert failsafe.mode(v) == expected


# ---------------------------------------------------------------------- divergence, landing
def _diverging(what: str) -> list[Any]:
    return [Note(2, f"diverging: {what}: holding, then landing"), Do(2, HOLD_THEN_LAND)]


DIVERGING = [
    ("within the bounds: nothing", vehicle(error_m=0.2), []),
    ("an error past max_error_m", vehicle(error_m=12.0), _diverging("an error of 12.0 m (limit 10 m)")),
    (
        "a speed past max_speed_m_s",
        vehicle(vel=np.array([16.0, 0.0, 0.0])),
        _diverging("a speed of 16.0 m/s (limit 15 m/s)"),
    ),
    ("higher than max_altitude_m", vehicle(at=(0.0, 0.0, 31.0)), _diverging("31.0 m high (limit 30 m)")),
    ("a state not finite", vehicle(at=(math.nan, 0.0, 5.0)), _diverging("its state is not finite")),
    ("no error recorded yet: the others still judged", vehicle(error_m=None), []),
    ("not flying our setpoints: not judged", vehicle(state=HOLDING, error_m=50.0), []),
]


@pytest.mark.parametrize(("v", "expected"), [r[1:] for r in DIVERGING], ids=[r[0] for r in DIVERGING])
def test_diverging(v: VehicleView, expected: list[Any]) -> None:
    assert failsafe.diverging(v, RULES) == expected


LAND_DUE = [
    (
        "held, its time come: landed",
        vehicle(state=HOLDING, land_at_s=NOW),
        [Mark(2, "land_at_s", None), Do(2, LAND)],
    ),
    ("held, not yet", vehicle(state=HOLDING, land_at_s=NOW + 0.1), []),
    ("no longer holding (released meanwhile): not landed", vehicle(state=RELEASED, land_at_s=NOW - 1.0), []),
    ("held with no landing time: held on", vehicle(state=HOLDING), []),
]


@pytest.mark.parametrize(("v", "expected"), [r[1:] for r in LAND_DUE], ids=[r[0] for r in LAND_DUE])
def test_land_due(v: VehicleView, expected: list[Any]) -> None:
    assert failsafe.land_due(v, NOW) == expected


@pytest.mark.parametrize(
    ("state", "now", "expected"),
    [
        (FLYING, NOW, NOW + 3.0),
        (WAITING, NOW, NOW + 3.0),
        (FLYING, None, 3.0),
        (HOLDING, NOW, None),
        (LOST, NOW, None),
    ],
)
def test_hold_then_land_holds_only_a_vehicle_flying_or_waiting(
    state: str, now: float | None, expected: Any
) -> None:
    assert failsafe.hold_then_land_at(state, now, RULES.hold_s) == expected


# ---------------------------------------------------------------------- setpoints and the fence
@pytest.mark.parametrize(
    ("eta_deg", "thrust", "expected"),
    [
        ((5.0, -5.0, 90.0), 0.5, ""),
        ((math.nan, 0.0, 0.0), 0.5, "a non-finite setpoint"),
        ((0.0, 0.0, 0.0), math.inf, "a non-finite setpoint"),
        ((0.0, 0.0, 0.0), 1.2, "thrust 1.2 outside 0..1"),
        ((0.0, 0.0, 0.0), -0.1, "thrust -0.1 outside 0..1"),
        ((40.0, 30.0, 0.0), 0.5, "a tilt of 48 deg past the limit"),
        ((45.5, 0.0, 0.0), 0.5, ""),  # the limit plus 1 deg of rounding
    ],
)
def test_setpoint_problem(eta_deg: tuple[float, float, float], thrust: float, expected: str) -> None:
    assert failsafe.setpoint_problem(np.radians(eta_deg), thrust, math.radians(45.0)) == expected


def test_a_refused_setpoint_holds_then_lands() -> None:
    assert failsafe.refused_setpoint(3, "a non-finite setpoint") == [
        Note(3, "a non-finite setpoint not sent: level at hover thrust, holding"),
        Do(3, HOLD_THEN_LAND),
    ]


FENCE = [
    ("inside: nothing", RULES, (29.0, -29.0, 29.0), []),
    (
        "outside: no setpoint, held",
        RULES,
        (31.0, 0.0, 5.0),
        [Do(2, HOLD), Note(2, "outside the geofence at [31.0, 0.0, 5.0]: no setpoint sent, holding")],
    ),
    (
        "below its floor",
        RULES,
        (0.0, 0.0, -1.5),
        [Do(2, HOLD), Note(2, "outside the geofence at [0.0, 0.0, -1.5]: no setpoint sent, holding")],
    ),
    ("no geofence configured: nothing", replace(RULES, geofence=None), (99.0, 0.0, 5.0), []),
    ("no state yet: nothing", RULES, None, []),
]


@pytest.mark.parametrize(("r", "pos", "expected"), [r[1:] for r in FENCE], ids=[r[0] for r in FENCE])
def test_geofence(r: Rules, pos: Any, expected: list[Any]) -> None:
    assert failsafe.geofence(2, None if pos is None else np.array(pos), r) == expected


# ---------------------------------------------------------------------- the leader
def _followers(*states: str) -> list[VehicleView]:
    return [vehicle(i + 1, s) for i, s in enumerate(states)]


LEADER = [
    ("the leader flying: nothing", RULES, vehicle(0), _followers(FLYING, FLYING), fleet(), []),
    (
        "the leader lost: the flying followers hold",
        RULES,
        vehicle(0, LOST),
        _followers(FLYING, RELEASED, FLYING),
        fleet(),
        [Mark(None, "leader_lost_at", NOW), Do(1, HOLD), Do(3, HOLD), Note(0, "leader lost: followers hold")],
    ),
    (
        "leader_lost: land",
        replace(RULES, leader_lost="land"),
        vehicle(0, LOST),
        _followers(FLYING, FLYING),
        fleet(),
        [Mark(None, "leader_lost_at", NOW), Do(1, LAND), Do(2, LAND), Note(0, "leader lost: followers land")],
    ),
    (
        "a pilot took the leader: the followers hold",
        replace(RULES, leader_lost="hold"),
        vehicle(0, RELEASED),
        _followers(FLYING),
        fleet(),
        [Mark(None, "leader_lost_at", NOW), Do(1, HOLD), Note(0, "leader released: followers hold")],
    ),
    (
        "hold_then_land: still holding before hold_s",
        RULES,
        vehicle(0, LOST),
        _followers(HOLDING, HOLDING),
        fleet(leader_lost_at=NOW - 2.9),
        [],
    ),
    (
        "hold_then_land: after hold_s the held followers land and the mission ends",
        RULES,
        vehicle(0, LOST),
        _followers(HOLDING, LOST, HOLDING),
        fleet(leader_lost_at=NOW - 3.0),
        [
            Do(1, LAND),
            Do(3, LAND),
            Mark(None, "mission_end_reason", "leader lost: followers held 3 s, landing"),
        ],
    ),
    (
        "hold_then_land: a mission already ended keeps its first reason",
        RULES,
        vehicle(0, LOST),
        _followers(HOLDING),
        fleet(leader_lost_at=NOW - 5.0, ending=True),
        [Do(1, LAND)],
    ),
    (
        "leader_lost: hold: held for good",
        replace(RULES, leader_lost="hold"),
        vehicle(0, LOST),
        _followers(HOLDING),
        fleet(leader_lost_at=NOW - 60.0),
        [],
    ),
]


@pytest.mark.parametrize(
    ("r", "lead", "followers", "f", "expected"), [r[1:] for r in LEADER], ids=[r[0] for r in LEADER]
)
def test_leader(
    r: Rules, lead: VehicleView, followers: list[VehicleView], f: FleetView, expected: list[Any]
) -> None:
    assert failsafe.leader(lead, followers, f, r) == expected


# ---------------------------------------------------------------------- separation
def _too_close(a: int, b: int, gap: str, held: list[int]) -> list[Any]:
    names = ["leader" if i == 0 else f"follower{i}" for i in (a, b)]
    return [
        *(Do(i, HOLD) for i in held),
        Note(a, f"{names[0]} and {names[1]} {gap} m apart (minimum 1 m): formation holds"),
        Mark(None, "mission_end_reason", "separation"),
    ]


SEPARATION = [
    ("far apart: nothing", [vehicle(0), vehicle(1, at=(6.0, 0.0, 5.0)), vehicle(2, at=(0.0, 6.0, 5.0))], []),
    (
        "two closer than the minimum: every flying vehicle holds, the mission ends",
        [vehicle(0), vehicle(1, at=(6.0, 0.0, 5.0)), vehicle(2, RELEASED, at=(6.8, 0.0, 5.0))],
        _too_close(1, 2, "0.80", held=[0, 1]),
    ),
    (
        "a lost vehicle where it may have drifted to at its last velocity",
        [vehicle(0), vehicle(1, LOST, at=(3.0, 0.0, 5.0), vel=np.array([-2.5, 0.0, 0.0]), kin_t=NOW - 1.0)],
        _too_close(0, 1, "0.50", held=[0]),
    ),
    (
        "... for LOST_DRIFT_S at most",
        [vehicle(0), vehicle(1, LOST, at=(3.0, 0.0, 5.0), vel=np.array([-1.0, 0.0, 0.0]), kin_t=NOW - 9.0)],
        [],
    ),
    ("a landed vehicle does not count", [vehicle(0), vehicle(1, LANDED, at=(0.2, 0.0, 5.0))], []),
    ("one vehicle seen: nothing", [vehicle(0), vehicle(1, kin_t=None, pos=None, vel=None)], []),
]


@pytest.mark.parametrize(("views", "expected"), [r[1:] for r in SEPARATION], ids=[r[0] for r in SEPARATION])
def test_separation(views: list[VehicleView], expected: list[Any]) -> None:
    assert failsafe.separation(views, NOW, RULES) == expected


# ---------------------------------------------------------------------- tolerance
TOLERANCE = [
    (
        "an excursion reported once, after tolerance_time_s",
        [
            (0.0, 0.6, None),
            (1.9, 0.7, None),
            (2.0, 0.65, "out of tolerance: error 0.70 m above 0.5 m for 2.0 s"),
            (3.0, 0.9, None),
        ],
    ),
    (
        "back within, then out again: a new excursion",
        [(0.0, 0.6, None), (1.0, 0.4, None), (2.5, 0.6, None), (4.0, 0.6, None)],
    ),
    (
        "no error recorded: the watch is not fed",
        [
            (0.0, 0.6, None),
            (2.0, None, None),
            (2.5, 0.6, "out of tolerance: error 0.60 m above 0.5 m for 2.5 s"),
        ],
    ),
]


@pytest.mark.parametrize("steps", [r[1] for r in TOLERANCE], ids=[r[0] for r in TOLERANCE])
def test_tolerance(steps: list[tuple[float, float | None, str | None]]) -> None:
    watch = ToleranceWatch(0.5, 2.0)
    for t, err, what in steps:
        expected = [Note(2, what)] if what is not None else []
        assert failsafe.tolerance(vehicle(error_m=err), watch, t) == expected, t
    assert failsafe.tolerance(vehicle(state=HOLDING, error_m=9.0), watch, 99.0) == []


# ---------------------------------------------------------------------- when the watch runs
def test_the_watch_runs_once_a_control_period_of_mission_time_or_of_the_loops_clock_when_silent() -> None:
    w = WatchSchedule(period_s=0.02, timeout_s=0.5)
    rows = [  # (mission time, loop clock, fleet silent for, due)
        (None, 0.0, 0.0, False),  # no mission time yet
        (1.000, 0.0, 0.0, True),
        (1.005, 0.001, 0.0, False),  # the same period
        (1.010, 0.002, 0.0, True),  # half a period on: the next one's telemetry
        (1.010, 0.010, 0.6, False),  # silent, but the loop's clock is within a period
        (1.010, 0.022, 0.6, True),  # silent, a period of the loop's clock on
        (1.010, 0.030, 0.6, False),
        (1.010, 0.042, 0.6, True),
    ]
    for now, alive, silent, due in rows:
        assert w.due(now, alive, silent) is due, (now, alive, silent)


# ---------------------------------------------------------------------- the end
def _landing(name: str, **kw: Any) -> Landing:
    fields = {"armed_by_us": True, "taken_over": False, "confirmed_disarmed": False, "lost": False}
    return Landing(name, **{**fields, **kw})


END = [
    ("armed by us, still armed: told to land", [_landing("a")], ["a"], 0.0, False),
    ("seen disarmed: done", [_landing("a", confirmed_disarmed=True)], [], 0.0, True),
    ("a pilot's: never told", [_landing("a", taken_over=True)], [], 0.0, True),
    ("armed by someone else: never told", [_landing("a", armed_by_us=False)], [], 0.0, True),
    ("only lost ones left: waited for LOST_LAND_WAIT_S", [_landing("a", lost=True)], ["a"], 5.0, True),
    ("... not before", [_landing("a", lost=True)], ["a"], 4.9, False),
    (
        "one that answers left: the whole wait",
        [_landing("a", lost=True), _landing("b")],
        ["a", "b"],
        60.0,
        False,
    ),
]


@pytest.mark.parametrize(("vs", "targets", "waited", "done"), [r[1:] for r in END], ids=[r[0] for r in END])
def test_landing_at_the_end(vs: list[Landing], targets: list[str], waited: float, done: bool) -> None:
    assert failsafe.landing_targets(vs) == targets
    assert failsafe.landing_done(vs, waited, 5.0) is done
