"""The flight's failsafe decisions, as pure functions of what is known: no bad setpoint is
sent (``setpoint_problem``), a vehicle lost, rebooted, taken over, diverging, fenced or too
close is acted on, and at the end every vehicle quadlink armed is told to land.

Snapshots in, actions out: a ``VehicleView`` (one vehicle as the watch sees it: its state,
when it was last heard, its mode, its trust counters, its error) and a ``FleetView`` (mission
time, the fleet's silence on the loop's own clock, the leader's loss) go in; an ordered list of
actions comes out, for the flight (``watch``) to carry out in that order: ``Note`` (an event),
``Do`` (hold, land, resume...) and ``Mark`` (the flight's own bookkeeping). Nothing here
touches a socket or a clock. Once a control period (``WatchSchedule``) the watch asks, per
vehicle, ``trust``, ``link``, ``mode``, ``diverging``, ``land_due``; then ``leader``,
``separation``, ``tolerance``; every tick asks ``geofence``; the end ``landing_targets``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .states import FLYING, HOLDING, LANDED, LANDING, LOST, RELEASED, WAITING
from .verdict import ToleranceWatch

Array = NDArray[np.float64]
Vec3 = tuple[float, float, float]

TILT_SLACK_RAD = math.radians(1.0)  # the inverter's limits, plus rounding
LOST_DRIFT_S = 2.0  # a lost vehicle is carried on at its last velocity for this long at most


def setpoint_problem(eta_enu_flu: Array, thrust_norm: float, tilt_max_rad: float) -> str:
    """Why an attitude + thrust setpoint must not be sent, or ""."""
    if not (np.all(np.isfinite(eta_enu_flu)) and math.isfinite(thrust_norm)):
        return "a non-finite setpoint"
    if not 0.0 <= thrust_norm <= 1.0:
        return f"thrust {thrust_norm:g} outside 0..1"
    tilt = math.acos(max(-1.0, min(1.0, math.cos(eta_enu_flu[0]) * math.cos(eta_enu_flu[1]))))
    if tilt > min(tilt_max_rad, math.pi / 2) + TILT_SLACK_RAD:
        return f"a tilt of {math.degrees(tilt):.0f} deg past the limit"
    return ""


@dataclass(frozen=True)
class Bounds:
    """What a vehicle flying our setpoints may not exceed (``limits`` in the config)."""

    error_m: float  # against where it should be
    speed_m_s: float
    altitude_m: float  # above the world origin


def divergence(pos: Array, vel: Array, error_m: float, b: Bounds) -> str:
    """Why a vehicle is diverging, or ""."""
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
        return "its state is not finite"
    if math.isfinite(error_m) and error_m > b.error_m:
        return f"an error of {error_m:.1f} m (limit {b.error_m:g} m)"
    speed = float(np.linalg.norm(vel))
    if speed > b.speed_m_s:
        return f"a speed of {speed:.1f} m/s (limit {b.speed_m_s:g} m/s)"
    if pos[2] > b.altitude_m:
        return f"{pos[2]:.1f} m high (limit {b.altitude_m:g} m)"
    return ""


def predicted(pos: Array, vel: Array, age_s: float) -> Array:
    """A lost vehicle's position carried on at its last velocity (for LOST_DRIFT_S at most)."""
    return np.asarray(pos + vel * min(max(age_s, 0.0), LOST_DRIFT_S))


@dataclass(frozen=True)
class Landing:
    """One vehicle at the end of the flight, as the landing decisions see it."""

    name: str
    armed_by_us: bool  # quadlink armed it (or took it over armed, in the air)
    taken_over: bool  # a pilot (or its own autopilot, link healthy) left our mode: never commanded
    confirmed_disarmed: bool  # its newest heartbeats all say disarmed
    lost: bool  # no telemetry now


def landing_targets(vehicles: list[Landing]) -> list[str]:
    """Who is still to be told to land: armed by us, not taken over, not yet seen disarmed."""
    return [v.name for v in vehicles if v.armed_by_us and not v.taken_over and not v.confirmed_disarmed]


def landing_done(vehicles: list[Landing], waited_s: float, lost_wait_s: float) -> bool:
    """Stop waiting: every target seen disarmed, or only lost ones left for lost_wait_s."""
    targets = set(landing_targets(vehicles))
    left = [v for v in vehicles if v.name in targets]
    return not left or (all(v.lost for v in left) and waited_s >= lost_wait_s)


# ---------------------------------------------------------------------- the watch's snapshots
@dataclass(frozen=True)
class Rules:
    """What the config says the failsafes do (``limits``, ``failsafe``, ``timeouts``)."""

    telemetry_timeout_s: float  # no telemetry this long (vehicle time): lost
    wall_loss_s: float  # the whole fleet silent this long on the loop's own clock: lost
    hold_s: float  # held this long, then landed
    leader_lost: str  # the followers, when the leader is lost: hold | land | hold_then_land
    bounds: Bounds
    min_separation_m: float
    geofence: tuple[Vec3, Vec3] | None = None  # (min, max) world ENU [m]


@dataclass(frozen=True)
class VehicleView:
    """One vehicle as the watch sees it, at one decision."""

    index: int
    name: str
    state: str
    is_leader: bool = False
    taken_over: bool = False  # a pilot's: never commanded
    kin_t: float | None = None  # mission time of the state it was last ticked on (None: none yet)
    pos: Array | None = None  # ... and that state: world ENU [m], [m/s]
    vel: Array | None = None
    newest_t: float | None = None  # mission time of its newest telemetry, ticked on or not
    error_m: float | None = None  # |error| of its newest tick (None: none recorded)
    lost_at_s: float | None = None
    back_wall: float | None = None  # loop wall time its telemetry came back after a loss
    heartbeat_wall: float | None = None  # loop wall time its newest heartbeat arrived
    in_offboard: bool = False  # its newest heartbeat: in the mode that follows our setpoints
    left_offboard: bool = False  # its two newest heartbeats: out of it (and no second talker)
    offboard_seen: bool = False  # a heartbeat has shown offboard since we switched it
    mode_name: str = "-"
    alerts: tuple[str, ...] = ()  # what its session refused or noticed since the last look
    rebooted: bool = False
    reboot_handled: bool = False
    position_reboots: int = 0  # new position timelines its session has seen ...
    positions_since_reboot: int = 0
    rebased: int = 0  # ... and the ones its clock offset was rebased for
    land_at_s: float | None = None  # held by a failsafe: land at this mission time


@dataclass(frozen=True)
class FleetView:
    """The fleet as the watch sees it, at one decision."""

    now: float  # mission time
    silent_s: float = 0.0  # since the newest telemetry of any vehicle, on the loop's own clock
    wall: float = 0.0  # the loop's wall clock
    leader_lost_at: float | None = None  # mission time the leader was lost
    ending: bool = False  # a failsafe has ended the mission


# ---------------------------------------------------------------------- the actions
HOLD, LAND, HOLD_THEN_LAND, RESUME = "hold", "land", "hold_then_land", "resume"
ASK_HEARTBEAT, REBASE_CLOCK = "ask_heartbeat", "rebase_clock"


@dataclass(frozen=True)
class Note:
    """An event: logged, shown, and (fails) a flight that did not go as it should."""

    vehicle: int | None  # None: the fleet
    what: str
    fails: bool = True


@dataclass(frozen=True)
class Do:
    """Tell a vehicle: HOLD (its autopilot's hold), LAND (unless a pilot's), HOLD_THEN_LAND
    (hold now, land after Rules.hold_s), RESUME (integrators reset, flying our setpoints
    again), ASK_HEARTBEAT (one now), REBASE_CLOCK (its clock offset, after a reboot)."""

    vehicle: int
    what: str


@dataclass(frozen=True)
class Mark:
    """The flight's own bookkeeping: a field of a vehicle (``FlightVehicle``), or of the
    flight itself (vehicle None: leader_lost_at, mission_end_reason)."""

    vehicle: int | None
    field: str
    value: object


Action = Note | Do | Mark


# ---------------------------------------------------------------------- when
@dataclass
class WatchSchedule:
    """Once per control period of mission time: the checks read telemetry, and nothing new
    has arrived between two passes of the same period. A fleet gone silent stops mission time
    with it: then once a period of the loop's own clock, or its loss would never be judged (a
    killed simulator left the loop waiting for ever)."""

    period_s: float
    timeout_s: float
    next_t: float = -math.inf
    next_alive: float = -math.inf

    def due(self, now: float | None, alive_s: float, silent_s: float) -> bool:
        stalled = silent_s > self.timeout_s and alive_s >= self.next_alive
        if now is None or (now < self.next_t and not stalled):
            return False
        self.next_t = now + 0.5 * self.period_s
        self.next_alive = alive_s + self.period_s
        return True


# ---------------------------------------------------------------------- one vehicle
def trust(v: VehicleView) -> list[Action]:
    """What the session refused becomes events (a refused packet alone fails nothing); a new
    position timeline rebases the clock; a reboot mid-mission releases the vehicle and tells it
    to land (its clock, its origin and its mode are new), unless a pilot has it."""
    out: list[Action] = [Note(v.index, what, fails=not what.startswith("refused")) for what in v.alerts]
    if v.position_reboots > v.rebased and v.positions_since_reboot > 0:
        # the newest position is the new timeline's
        out += [Mark(v.index, "rebased", v.position_reboots), Do(v.index, REBASE_CLOCK)]
    if v.rebooted and not v.reboot_handled:
        out.append(Mark(v.index, "reboot_handled", True))
        if v.taken_over:
            out.append(Note(v.index, f"rebooted mid-mission (a pilot's, {v.state}): left alone"))
        elif v.state not in (LANDING, LANDED):
            out.append(Note(v.index, f"rebooted mid-mission (was {v.state}): released, told to land"))
            out.append(Do(v.index, LAND))
    return out


def link(v: VehicleView, f: FleetView, r: Rules) -> list[Action]:
    """Lost: its newest telemetry (ticked on or not) older than the timeout on the fleet's
    clock, or the whole fleet silent on the loop's own clock (a fleet that died, or a network
    gone, stops the vehicles' clocks with it). Back: decided on a heartbeat sent after the link
    came back (the last one before the loss still says OFFBOARD, while the autopilot's own
    failsafe has long taken it): a pilot's is left alone; one still in offboard resumes (unless
    the formation is failing safe); the leader, or anyone while the leader is lost, is told to
    land; the others are released (still ours to land at the end)."""
    if v.kin_t is None or not math.isfinite(v.kin_t) or v.state == LANDED:
        return []
    # The newest telemetry received, ticked on or not (a follower's tick may be waiting a few
    # ms for the leader's of the same time): its age, on the fleet's clock.
    newest = v.newest_t if v.newest_t is not None else v.kin_t
    age = f.now - max(v.kin_t, newest)
    timeout = r.telemetry_timeout_s
    # ... and on the loop's own clock when the whole fleet is silent: a fleet that died (or a
    # network gone) stops the vehicles' clocks with it, so vehicle time cannot tell
    if f.silent_s > max(timeout, r.wall_loss_s):
        age = max(age, f.silent_s)
    i = v.index
    if v.state != LOST and age > timeout:
        return [
            Mark(i, "state", LOST),
            Mark(i, "lost_at_s", f.now),
            Note(i, f"lost: no telemetry for {age:.2f} s: no more setpoints"),
        ]
    if not (v.state == LOST and age < timeout):
        return []
    out: list[Action] = []
    back = v.back_wall
    if back is None:
        # Ask for one now rather than wait up to a second for the next: a short dropout can
        # still be resumed before the autopilot's own loss timeout.
        back = f.wall
        out += [Mark(i, "back_wall", back), Do(i, ASK_HEARTBEAT)]
    if v.heartbeat_wall is None or v.heartbeat_wall <= back:
        return out
    out.append(Mark(i, "back_wall", None))
    gone = f.now - (v.lost_at_s or f.now)
    mode = v.mode_name
    if v.taken_over:  # a pilot's, whatever it is in now: never commanded
        out += [
            Mark(i, "state", RELEASED),
            Note(i, f"link back after {gone:.1f} s, in {mode}: a pilot's, left alone"),
        ]
    elif v.in_offboard and f.leader_lost_at is None and not f.ending:
        why = f"link back after {gone:.1f} s, still in {mode}: resumed"
        out += [Do(i, RESUME), Note(i, f"{why} (integrators reset)")]
    elif v.is_leader or f.leader_lost_at is not None:
        # The formation is failing safe over the leader's loss: it has nothing to come back
        # to, and is not left hovering in its autopilot's hold meanwhile
        out += [Do(i, LAND), Note(i, f"link back after {gone:.1f} s, in {mode}: released, told to land")]
    else:  # its own failsafe took it: still ours to land at the end
        out += [Mark(i, "state", RELEASED), Note(i, f"link back after {gone:.1f} s, in {mode}: released")]
    return out


def mode(v: VehicleView) -> list[Action]:
    """Flying our setpoints, seen in offboard since the switch, then out of it: a pilot (or
    its own autopilot, link healthy) took it: released, never fought."""
    out: list[Action] = []
    seen = v.offboard_seen
    if v.state == FLYING and v.in_offboard and not seen:
        seen = True  # the heartbeat has caught up with the accepted mode switch
        out.append(Mark(v.index, "offboard_seen", True))
    if v.state == FLYING and seen and v.left_offboard:
        out += [
            Mark(v.index, "state", RELEASED),
            Mark(v.index, "taken_over", True),
            Note(v.index, f"left offboard (now {v.mode_name}): released, not fought"),
        ]
    return out


def diverging(v: VehicleView, r: Rules) -> list[Action]:
    """Flying, and beyond the bounds (``divergence``): held, then landed."""
    if v.state != FLYING or v.kin_t is None or v.pos is None or v.vel is None:
        return []
    error = v.error_m if v.error_m is not None else math.nan
    why = divergence(v.pos, v.vel, error, r.bounds)
    if not why:
        return []
    return [Note(v.index, f"diverging: {why}: holding, then landing"), Do(v.index, HOLD_THEN_LAND)]


def land_due(v: VehicleView, now: float) -> list[Action]:
    """Held by a failsafe for its time, still holding: landed."""
    if v.land_at_s is not None and now >= v.land_at_s and v.state == HOLDING:
        return [Mark(v.index, "land_at_s", None), Do(v.index, LAND)]
    return []


def hold_then_land_at(state: str, now: float | None, hold_s: float) -> float | None:
    """HOLD_THEN_LAND: the mission time to land at, for a vehicle flying or waiting (None: it
    is not held, whatever else it is doing)."""
    if state not in (FLYING, WAITING):
        return None
    return (now or 0.0) + hold_s


def refused_setpoint(index: int, problem: str) -> list[Action]:
    """A command ``setpoint_problem`` refused (the caller sent level at hover thrust instead):
    held, then landed."""
    return [Note(index, f"{problem} not sent: level at hover thrust, holding"), Do(index, HOLD_THEN_LAND)]


def geofence(index: int, pos: Array | None, r: Rules) -> list[Action]:
    """Outside the geofence: no setpoint sent (the caller's), held."""
    if r.geofence is None or pos is None:
        return []
    lo, hi = r.geofence
    if np.all(pos >= lo) and np.all(pos <= hi):
        return []
    where = ", ".join(f"{c:.1f}" for c in pos)
    return [Do(index, HOLD), Note(index, f"outside the geofence at [{where}]: no setpoint sent, holding")]


# ---------------------------------------------------------------------- the formation
def leader(lead: VehicleView, followers: Sequence[VehicleView], f: FleetView, r: Rules) -> list[Action]:
    """The leader not flying our setpoints any more (lost, released, held, landing): the
    flying followers hold (or land, ``leader_lost: land``); with ``hold_then_land`` the held
    ones land after hold_s and the mission ends."""
    if lead.state == FLYING or f.leader_lost_at is not None:
        if f.leader_lost_at is not None:
            return _leader_lost_followup(lead, followers, f, r)
        return []
    action = r.leader_lost
    out: list[Action] = [Mark(None, "leader_lost_at", f.now)]
    out += [Do(v.index, HOLD if action != "land" else LAND) for v in followers if v.state == FLYING]
    out.append(Note(lead.index, f"leader {lead.state}: followers {'land' if action == 'land' else 'hold'}"))
    return out


def _leader_lost_followup(
    lead: VehicleView, followers: Sequence[VehicleView], f: FleetView, r: Rules
) -> list[Action]:
    assert f.leader_lost_at is not None
    if not (r.leader_lost == "hold_then_land" and f.now - f.leader_lost_at >= r.hold_s):
        return []
    out: list[Action] = [Do(v.index, LAND) for v in followers if v.state == HOLDING]
    if not f.ending:
        out.append(
            Mark(None, "mission_end_reason", f"leader {lead.state}: followers held {r.hold_s:g} s, landing")
        )
    return out


def separation(vehicles: Sequence[VehicleView], now: float, r: Rules) -> list[Action]:
    """Every vehicle, a lost one where it may have drifted to since its last report: the
    closest pair nearer than the minimum holds the formation (every flying vehicle) and ends
    the mission."""
    seen = [v for v in vehicles if v.kin_t is not None and v.pos is not None and v.state not in (LANDED,)]
    if len(seen) < 2:
        return []
    pos = np.array(
        [
            predicted(v.pos, v.vel, now - v.kin_t) if v.state == LOST else v.pos
            for v in seen
            if v.pos is not None and v.vel is not None and v.kin_t is not None
        ]
    )
    gaps = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
    gaps[np.diag_indices(len(seen))] = np.inf
    limit = r.min_separation_m
    i, j = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
    gap = float(gaps[i, j])
    if gap >= limit:
        return []
    a, b = seen[min(i, j)], seen[max(i, j)]
    out: list[Action] = [Do(v.index, HOLD) for v in vehicles if v.state == FLYING]
    out.append(
        Note(a.index, f"{a.name} and {b.name} {gap:.2f} m apart (minimum {limit:g} m): formation holds")
    )
    out.append(Mark(None, "mission_end_reason", "separation"))
    return out


def tolerance(v: VehicleView, watch: ToleranceWatch, now: float) -> list[Action]:
    """Flying with an error recorded: its excursion above its tolerance (``verdict``; watch
    is its memory of the excursion, updated) once it has lasted its time, reported once."""
    if v.state != FLYING or v.error_m is None:
        return []
    what = watch.update(now, v.error_m)
    return [Note(v.index, what)] if what is not None else []
