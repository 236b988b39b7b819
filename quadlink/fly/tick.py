"""The tick planner: which vehicle's telemetry is answered, when, with what kind of setpoint,
and over which horizon (DESIGN.md s3). Pure decisions on numbers and states: the flight's
loop reads the telemetry, asks these, and does what they say (``setpoints``, ``mission``).

* ``answer``: a new LOCAL_POSITION_NED is a tick; by the phase and the vehicle's state it is
  answered by the identification's step, by an idle setpoint, by a control tick, or not at all.
* ``waits_for_leader``: a follower's tick waits (a few ms at most) for the leader's state of
  the same time.
* ``horizon``: how far ahead of its telemetry a tick predicts (its measured loop delay).
* ``idle_thrust`` and ``stream_window``: before the mission every telemetry is answered, and
  the unbroken stream PX4 wants before OFFBOARD is counted.
* ``timesync_due``: when a vehicle's next TIMESYNC goes out (before its setpoint).
"""

from __future__ import annotations

from .states import FLYING, WAITING

# The flight's phases (``mission.Mission``)
CONNECTING, STREAMING, IDENTIFYING, MISSION, ENDING = (
    "connecting",
    "streaming",
    "identifying",
    "mission",
    "ending",
)

# What a telemetry is answered with
IDENTIFY, IDLE, CONTROL, NOTHING = "identify", "idle", "control", "nothing"

LEADER_WAIT_S = 0.003  # wall time a follower's tick may wait for the leader's same-time state
LOCKSTEP_LEADER_WAIT_S = 0.03  # ... when a lockstep simulator sends it with theirs (unless lost)
NEW_STREAM_GAP_MS = 400  # a gap this long between answers starts a new stream


def answer(phase: str, state: str, started: bool) -> str:
    """What a vehicle's new telemetry gets (state: the vehicle's, ``vehicle``; started: the
    mission clock runs): IDENTIFY, IDLE (before the mission, or waiting in it), CONTROL
    (flying our setpoints in the mission), or NOTHING (held, lost, released, landing...)."""
    if phase == IDENTIFYING:
        return IDENTIFY
    if phase in (CONNECTING, STREAMING) or (phase == MISSION and state == WAITING):
        return IDLE
    if phase == MISSION and state == FLYING and started:
        return CONTROL
    return NOTHING


def leader_wait_s(lockstep: bool) -> float:
    """In lockstep the leader's report of the same stamp is sure to come (it is sent with the
    followers'): wait for it longer than on a real link, so that a busy machine cannot change
    which leader state a follower's tick uses (and a replay can rebuild it)."""
    return LOCKSTEP_LEADER_WAIT_S if lockstep else LEADER_WAIT_S


def waits_for_leader(
    t_s: float, leader_t_s: float, period_ms: float, since: float | None, wall: float, wait_s: float
) -> tuple[bool, float | None]:
    """A flying follower's newest report at fleet time t_s, the leader's at leader_t_s: (wait,
    since), wait meaning its tick is put off to a later pass, since the wall time the wait began.
    The same moment within a quarter period: clocks a millisecond apart (a stamp's rounding,
    an offset following a drift) are not waited out; the leader's previous report, a period
    behind, is, for wait_s of the loop's wall clock at most."""
    if leader_t_s >= t_s - 0.25 * period_ms * 1e-3:
        return False, since
    if since is None:
        since = wall
    return wall - since < wait_s, since


def horizon(lag_s: float | None, prediction: bool) -> float:
    """How far ahead of its telemetry a tick predicts [s]: the vehicle's measured loop delay
    (TIMESYNC) with ``flight.prediction``, else 0."""
    return (lag_s or 0.0) if prediction else 0.0


def idle_thrust(
    armed: bool,
    connecting: bool,
    taking_off_guided: bool,
    airborne: bool,
    hover_throttle: float | None,
) -> float | None:
    """The idle setpoint's thrust before the mission (level at the current heading): idle on
    the ground, hover in the air (after a take-off) so that the switch to offboard is seamless;
    None: no setpoint at all, to a vehicle someone else armed (armed while connecting) or
    during an ArduPilot take-off (GUIDED would take the setpoint over the climb)."""
    if (armed and connecting) or taking_off_guided:
        return None
    return hover_throttle if airborne and hover_throttle is not None else 0.0


def stream_window(stamp_ms: int, first_ms: int, last_ms: int) -> tuple[int, int]:
    """(first, last) stamps of the unbroken stream of answers once stamp_ms is answered too:
    PX4 wants one unbroken for > 1 s before it takes OFFBOARD."""
    if stamp_ms - last_ms > NEW_STREAM_GAP_MS or first_ms < 0:
        first_ms = stamp_ms  # a new stream
    return first_ms, stamp_ms


def timesync_due(stamp_ms: int, due_ms: float, hz: float) -> float | None:
    """The stamp the next TIMESYNC is due at if one goes out with this telemetry, else None."""
    if stamp_ms >= due_ms:
        return stamp_ms + 1000.0 / hz
    return None
