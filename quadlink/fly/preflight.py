"""Before anything flies: identify each vehicle, set up its streams, read and set the
parameters that change what a setpoint means, put it in the world frame, and check it."""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass

import numpy as np

from quadlink.config.scenario import Scenario
from quadlink.model.frames import geodetic_to_enu
from quadlink.model.mission import travel_time
from quadlink.model.trajectory import Trajectory

from ..control.constants import GRAVITY
from ..errors import FlightError
from ..mavlink import mav, signing
from ..mavlink.codec import ThrustProfile
from ..mavlink.session import ARDUPILOT, PX4, Pending, Session
from .io import FlightIO
from .vehicle import FlightVehicle

STREAM_CHECK_S = 0.5  # vehicle seconds of telemetry the stream-rate check looks at
GUID_OPTIONS_THRUST = 8  # ArduPilot: SET_ATTITUDE_TARGET thrust is thrust, not a climb rate
MAX_JOIN_M = 3.0  # farther from its start place than this, a vehicle does not fly (its join path
# would cross the formation's: only the desired positions are checked for separation)


@dataclass
class Check:
    name: str
    ok: bool
    detail: str


def where(v: FlightVehicle) -> str:
    return f"{v.name} ({v.session.link.url})"


# Refused packets (and none accepted) before a vehicle's signing is judged wrong at once, rather
# than at the heartbeat timeout: a vehicle streams hundreds a second, a stray packet is one.
SIGNING_EARLY_REFUSALS = 20
SIGNING_PROBLEMS = {
    signing.NO_KEY: "its packets are signed (MAVLink 2 signing) but no key is configured: set links.signing",
    signing.UNSIGNED: (
        "its packets are not signed, but a signing key is configured (links.signing or its "
        "signing_key_file): set the same key up on the vehicle, or remove the key from the config"
    ),
    signing.BAD_SIGNATURE: (
        "its packets' signatures do not verify with the configured key (signed with another key?): "
        "check links.signing or its signing_key_file against the vehicle's key"
    ),
    signing.REPLAYED: "its signed packets are replays (timestamps not newer than ones already taken)",
    signing.TOO_OLD: (
        "its signed packets' timestamps are more than a minute behind ours (MAVLink 2 signing): "
        "the vehicle's clock is not set (GPS time)"
    ),
}


def signing_problem(v: FlightVehicle, final: bool) -> str | None:
    """Why nothing of a vehicle gets through its link's signing, or None: judged once enough
    packets were refused and none accepted, or (final) at the end of the wait."""
    link, s = v.session.link, v.session
    if s.heartbeat is not None or link.received > 0 or not link.refused:
        return None
    if not final and link.signing_refused < SIGNING_EARLY_REFUSALS:
        return None
    verdict = max(link.refused, key=lambda k: link.refused[k])
    return f"{v.name}: {SIGNING_PROBLEMS[verdict]} ({link.signing_refused} packets refused on {link.url})"


def wait_heartbeats(io: FlightIO, timeout_s: float) -> None:
    def all_heard() -> bool:
        for v in io.vehicles:
            problem = signing_problem(v, final=False)
            if problem is not None:
                raise FlightError(problem)
        return all(v.session.heartbeat is not None for v in io.vehicles)

    try:
        io.wait_for("", all_heard, timeout_s, poll_s=0.05)
    except FlightError as exc:
        if str(exc):
            raise
        for v in io.vehicles:
            problem = signing_problem(v, final=True)
            if problem is not None:
                raise FlightError(problem) from None
        silent = [v for v in io.vehicles if v.session.heartbeat is None]
        names = ", ".join(where(v) for v in silent)
        raise FlightError(f"{names}: no HEARTBEAT from an autopilot within {timeout_s:g} s") from None
    for v in io.vehicles:
        s = v.session
        if s.autopilot not in (PX4, ARDUPILOT):
            raise FlightError(f"{where(v)}: {s.autopilot} is neither PX4 nor ArduPilot")
        if v.cfg.autopilot != "auto" and v.cfg.autopilot != s.autopilot:
            raise FlightError(f"{where(v)}: the config says {v.cfg.autopilot}, the vehicle is {s.autopilot}")
        io.log(f"  {v.name}: {s.autopilot} system {s.sysid} on {s.link.url}, mode {s.mode_name}")


def _resolve(io: FlightIO, pendings: list[tuple[FlightVehicle, Pending]], timeout_s: float) -> None:
    io.wait_for("", lambda: all(p.done for _, p in pendings), timeout_s)


def setup_streams(io: FlightIO, telemetry_hz: float, timeout_s: float, need_home: bool = True) -> None:
    """Ask for the telemetry the loop needs, at its rate; check the answers and the rates."""
    streams = [
        (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, telemetry_hz, True),
        (mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, telemetry_hz, True),
        (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1.0, False),  # for the log; origins use HOME_POSITION
        (mav.MAVLINK_MSG_ID_SYS_STATUS, 1.0, False),
        (mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0, False),
    ]
    for msg_id, hz, required in streams:
        pend = [(v, v.session.set_message_interval(msg_id, hz)) for v in io.vehicles]
        _resolve(io, pend, timeout_s)
        name = mav.mavlink_map[msg_id].msgname
        for v, p in pend:
            if not p.ok and required:
                raise FlightError(f"{where(v)}: {name} at {hz:g} Hz refused: {p.error}")
            if not p.ok:
                io.log(f"  {v.name}: warning: {name} at {hz:g} Hz: {p.error}")
    # ATTITUDE repeats ATTITUDE_QUATERNION as Euler angles: not needed on this link, and
    # decoding it would cost a third of the loop's time. Refusal is harmless.
    for v in io.vehicles:
        v.session.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, -1)
        v.session.telemetry.position_stamps.clear()
    wait_ready(io, timeout_s, need_home)

    def enough() -> bool:
        return all(
            len(s) >= 5 and s[-1] - s[0] >= STREAM_CHECK_S * 1000.0
            for s in (v.session.telemetry.position_stamps for v in io.vehicles)
        )

    try:
        io.wait_for("", enough, timeout_s)
    except FlightError:
        slow = [v for v in io.vehicles if len(v.session.telemetry.position_stamps) < 5]
        raise FlightError(
            f"{', '.join(where(v) for v in slow)}: LOCAL_POSITION_NED does not arrive "
            f"(requested {telemetry_hz:g} Hz)"
        ) from None
    for v in io.vehicles:
        rate = v.session.telemetry.position_rate_hz()
        if rate < 0.9 * telemetry_hz:
            io.log(
                f"  {v.name}: warning: LOCAL_POSITION_NED arrives at {rate:.1f} Hz of {telemetry_hz:g} Hz "
                "requested (a lossy link: every lost sample is a tick skipped)"
            )
        if rate < 0.5 * telemetry_hz:
            raise FlightError(
                f"{where(v)}: LOCAL_POSITION_NED arrives at {rate:.1f} Hz (vehicle time), "
                f"{telemetry_hz:g} Hz requested"
            )
        if v.session.telemetry.attitude is None:
            raise FlightError(f"{where(v)}: no ATTITUDE_QUATERNION")


READY_REPORT_S = 5.0  # wall seconds between the lines saying what the readiness wait waits for
_EKF_GOOD = mav.EKF_POS_HORIZ_ABS | mav.EKF_PRED_POS_HORIZ_ABS


def not_ready(session: Session, need_home: bool = True) -> list[str]:
    """What a vehicle still lacks before its position estimate can be flown on (empty: ready).
    ArduPilot sends no LOCAL_POSITION_NED until its EKF has an origin (35-40 s after boot in
    SITL); PX4 streams it before the estimate is valid, and says ready with HOME_POSITION and
    its pre-arm bit (DESIGN.md s8)."""
    t = session.telemetry
    lacks = []
    if len(t.position_stamps) < 2:
        lacks.append("no LOCAL_POSITION_NED yet")
    if need_home and t.home is None:
        lacks.append("no HOME_POSITION")
    if t.prearm_ok is False:
        lacks.append("pre-arm checks failing")
    if t.ekf_flags is not None and (
        t.ekf_flags & _EKF_GOOD != _EKF_GOOD or t.ekf_flags & mav.EKF_CONST_POS_MODE
    ):
        lacks.append("EKF has no horizontal position")
    return lacks


def _grouped(waiting: list[tuple[FlightVehicle, list[str]]]) -> str:
    """'leader, follower1: no HOME_POSITION; follower2: ...': vehicles that lack the same, once."""
    by: dict[str, list[str]] = {}
    for v, lacks in waiting:
        by.setdefault(", ".join(lacks), []).append(v.name)
    return "; ".join(f"{', '.join(names)}: {what}" for what, names in by.items())


def wait_ready(io: FlightIO, timeout_s: float, need_home: bool = True) -> None:
    """Wait (up to timeout_s) until every vehicle's estimate is valid, saying what it waits for."""
    started = time.monotonic()
    next_report = started + 1.0
    next_ask = started

    def ready() -> bool:
        nonlocal next_report, next_ask
        waiting = [(v, not_ready(v.session, need_home)) for v in io.vehicles]
        waiting = [(v, lacks) for v, lacks in waiting if lacks]
        now = time.monotonic()
        if waiting and now >= next_ask:
            next_ask = now + 2.0
            for v, _ in waiting:
                if v.session.telemetry.home is None:
                    v.session.request_message(mav.MAVLINK_MSG_ID_HOME_POSITION)
        if waiting and now >= next_report:
            next_report = now + READY_REPORT_S
            what = _grouped(waiting)
            io.log(f"  waiting for the position estimates ({now - started:.0f} of {timeout_s:g} s): {what}")
        return not waiting

    try:
        io.wait_for("", ready, timeout_s, poll_s=0.02)
    except FlightError:
        what = "; ".join(
            f"{where(v)}: {', '.join(lacks)}"
            for v in io.vehicles
            if (lacks := not_ready(v.session, need_home))
        )
        texts = [
            f"{v.name}: {v.session.statustext[-1]}"
            for v in io.vehicles
            if not_ready(v.session, need_home) and v.session.statustext
        ]
        said = f" (last said: {'; '.join(texts)})" if texts else ""
        raise FlightError(f"not ready after {timeout_s:g} s (timeouts.preflight_s): {what}{said}") from None


def read_parameters(
    io: FlightIO, s: Scenario, timeout_s: float, known_hover: float | None = None
) -> list[Check]:
    """PX4: report COM_OF_LOSS_T and COM_OBL_RC_ACT. ArduPilot: set GUID_OPTIONS bit 3 and
    read it back. Both: the hover throttle when the config leaves it to the vehicle."""
    checks: list[Check] = []
    for v in io.vehicles:
        names = ["COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_THR_HOVER"] if v.session.autopilot == PX4 else []
        if v.session.autopilot == ARDUPILOT:
            names = ["GUID_OPTIONS", "GUID_TIMEOUT", "MOT_THST_HOVER"]
        pend = [(v, v.session.read_param(n)) for n in names]
        _resolve(io, pend, timeout_s)
        got = {n: p.value for n, (_, p) in zip(names, pend, strict=True) if p.ok}
        if v.session.autopilot == PX4:
            checks.append(_px4_params(v, got))
        else:
            checks.append(_ardupilot_guid_options(io, v, got, timeout_s))
        hover_param = "MPC_THR_HOVER" if v.session.autopilot == PX4 else "MOT_THST_HOVER"
        hover = v.cfg.hover_throttle if v.cfg.hover_throttle is not None else got.get(hover_param)
        if known_hover is not None and v.cfg.hover_throttle is None:
            hover = known_hover  # an embedded fleet's true hover: the simulator is ours
        if hover is None or not 0.05 < hover < 0.95:
            raise FlightError(
                f"{where(v)}: no hover throttle: set vehicles[].hover_throttle or {hover_param}"
            )
        if v.cfg.hover_throttle is None and v.session.autopilot == ARDUPILOT and known_hover is None:
            io.log(
                f"  {v.name}: warning: hover throttle from MOT_THST_HOVER ({hover:.3f}); ArduPilot's real "
                "hover is often lower (SITL: 0.355 against 0.39): set vehicles[].hover_throttle"
            )
        v.profile = ThrustProfile(float(hover), s.airframe.mass_kg * GRAVITY)
    return checks


def _px4_params(v: FlightVehicle, got: dict[str, float | None]) -> Check:
    loss_t = got.get("COM_OF_LOSS_T")
    action = got.get("COM_OBL_RC_ACT")
    actions = {0: "position hold", 1: "altitude hold", 2: "manual", 3: "return", 4: "land", 5: "hold"}
    if loss_t is None or action is None:
        return Check(
            f"{v.name}: offboard-loss parameters", False, "COM_OF_LOSS_T / COM_OBL_RC_ACT unreadable"
        )
    what = actions.get(round(action), f"action {action:g}")
    return Check(
        f"{v.name}: offboard loss", True, f"after COM_OF_LOSS_T = {loss_t:g} s: {what} (COM_OBL_RC_ACT)"
    )


def _ardupilot_guid_options(
    io: FlightIO, v: FlightVehicle, got: dict[str, float | None], timeout_s: float
) -> Check:
    value = got.get("GUID_OPTIONS")
    if value is None:
        raise FlightError(
            f"{where(v)}: GUID_OPTIONS unreadable: refusing to fly (thrust would be a climb rate)"
        )
    if not int(value) & GUID_OPTIONS_THRUST:
        p = v.session.write_param("GUID_OPTIONS", float(int(value) | GUID_OPTIONS_THRUST), integer=True)
        _resolve(io, [(v, p)], timeout_s)
        back = v.session.read_param("GUID_OPTIONS")
        _resolve(io, [(v, back)], timeout_s)
        if not back.ok or back.value is None or not int(back.value) & GUID_OPTIONS_THRUST:
            raise FlightError(
                f"{where(v)}: GUID_OPTIONS bit 3 did not stick (reads {back.value}): refusing to fly, "
                "SET_ATTITUDE_TARGET thrust would be read as a climb rate"
            )
        value = back.value
    timeout = got.get("GUID_TIMEOUT")
    return Check(
        f"{v.name}: GUID_OPTIONS",
        True,
        f"{int(value)} (bit 3 set: thrust is thrust); GUID_TIMEOUT "
        f"{'?' if timeout is None else f'{timeout:g}'} s",
    )


def place_in_world(io: FlightIO, s: Scenario, timeout_s: float, spawn_origins: bool) -> None:
    """Each vehicle's local origin in the world ENU frame: from HOME_POSITION against a common
    GPS origin, or from the config's offsets. A vehicle whose origin is unknown does not fly."""
    if s.flight.world_frame == "offsets":
        for v in io.vehicles:
            origin = v.cfg.spawn_enu_m if spawn_origins else v.cfg.origin_enu_m
            v.origin_enu = np.array(origin, dtype=np.float64)
        return
    for v in io.vehicles:
        if v.session.telemetry.home is None:
            v.session.request_message(mav.MAVLINK_MSG_ID_HOME_POSITION)
    try:
        io.wait_for("", lambda: all(v.session.telemetry.home is not None for v in io.vehicles), timeout_s)
    except FlightError:
        missing = [where(v) for v in io.vehicles if v.session.telemetry.home is None]
        raise FlightError(
            f"{', '.join(missing)}: no HOME_POSITION within {timeout_s:g} s: its origin is unknown, "
            "it does not fly (or use world.frame: offsets)"
        ) from None
    leader = next(v for v in io.vehicles if v.role == "leader")
    assert leader.session.telemetry.home is not None
    h0 = leader.session.telemetry.home
    origin = s.flight.gps_origin or (h0.lat_deg, h0.lon_deg, h0.alt_m)
    for v in io.vehicles:
        h = v.session.telemetry.home
        assert h is not None
        v.origin_enu = geodetic_to_enu(h.lat_deg, h.lon_deg, h.alt_m, origin)
    io.log(f"  world origin: lat {origin[0]:.7f}, lon {origin[1]:.7f}, alt {origin[2]:.2f} m")


def checks(
    io: FlightIO,
    s: Scenario,
    starts: dict[str, np.ndarray],
    reference: Trajectory | None = None,
    frame_yaw: float | None = None,
) -> list[Check]:
    """Telemetry fresh, position valid, battery, ground, the formation's geometry (flown on
    ``reference``, the mission's: the configured one turned to the leader's heading)."""
    out: list[Check] = []
    timeout = s.flight.telemetry_timeout_s
    newest = max(v.session.telemetry.position_wall for v in io.vehicles)
    for v in io.vehicles:
        t = v.session.telemetry
        age = newest - t.position_wall
        out.append(
            Check(
                f"{v.name}: telemetry fresh", age < timeout and t.attitude is not None, f"{age * 1e3:.0f} ms"
            )
        )
        pos = v.world_position()
        ok = pos is not None and bool(np.all(np.isfinite(pos)))
        detail = "unknown" if pos is None else "[" + ", ".join(f"{c:.2f}" for c in pos) + "] m (world ENU)"
        out.append(Check(f"{v.name}: position valid", ok, detail))
        if t.battery_remaining is not None and t.battery_remaining >= 0:
            pct = t.battery_remaining
            out.append(Check(f"{v.name}: battery", pct >= s.flight.battery_min_pct, f"{pct} %"))
        if s.flight.start == "ground" and t.landed_state not in (None, mav.MAV_LANDED_STATE_UNDEFINED):
            ground = t.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
            out.append(Check(f"{v.name}: on the ground", ground, "landed" if ground else "in the air"))
        if v.session.armed:
            out.append(Check(f"{v.name}: disarmed", False, "already armed: someone else is flying it"))
        if pos is not None and v.name in starts:
            gap = float(np.linalg.norm((pos - starts[v.name])[:2]))  # before any take-off
            join = travel_time(gap, s.flight.join_speed_m_s, s.flight.join_accel_m_s2)
            how = f"joins it in {join:.1f} s" if gap >= s.flight.join_min_m else "in place"
            out.append(
                Check(
                    f"{v.name}: at its start",
                    gap <= MAX_JOIN_M,
                    f"{gap:.2f} m from where the formation starts it ({how}; at most {MAX_JOIN_M:g} m)",
                )
            )
    out += formation_checks(s, reference, frame_yaw)
    return out


def desired_positions(
    s: Scenario, t: np.ndarray, reference: Trajectory | None = None, frame_yaw: float | None = None
) -> np.ndarray:
    """Where the formation puts every vehicle (T, n, 3), leader first, over times t; the slots
    turned by frame_yaw (the mission plan's), else by the reference's yaw."""
    ref = (reference or s.reference)(t)
    d, _ = s.formation.offsets(t)
    yaw = ref.yaw if frame_yaw is None else np.full(t.shape, frame_yaw)
    c, sn = np.cos(yaw), np.sin(yaw)
    world = np.empty_like(d)
    world[..., 0] = c[:, None] * d[..., 0] - sn[:, None] * d[..., 1]
    world[..., 1] = sn[:, None] * d[..., 0] + c[:, None] * d[..., 1]
    world[..., 2] = d[..., 2]
    out = np.concatenate([ref.pos[:, None, :], ref.pos[:, None, :] + world], axis=1)
    if s.flight.start == "takeoff":  # the reference starts at the take-off altitude
        out[..., 2] += s.flight.takeoff_altitude_m
    return out


def formation_checks(
    s: Scenario, reference: Trajectory | None = None, frame_yaw: float | None = None
) -> list[Check]:
    """Desired positions over the whole mission: pairwise separation and the geofence, the
    slots in the mission's frame (without a flight: the reference's yaw)."""
    t = np.arange(0.0, s.duration_s + 1e-9, 0.1)
    pos = desired_positions(s, t, reference, frame_yaw)
    lim = s.limits
    closest = math.inf
    for i, j in itertools.combinations(range(pos.shape[1]), 2):
        closest = min(closest, float(np.min(np.linalg.norm(pos[:, i] - pos[:, j], axis=1))))
    out = [
        Check(
            "formation: separation",
            closest >= lim.min_separation_m,
            f"closest desired pair {closest:.2f} m (limit {lim.min_separation_m:g} m)",
        )
    ]
    if lim.geofence_min_enu_m is not None and lim.geofence_max_enu_m is not None:
        lo, hi = np.array(lim.geofence_min_enu_m), np.array(lim.geofence_max_enu_m)
        inside = bool(np.all((pos >= lo) & (pos <= hi)))
        span = f"{_vec(pos.min(axis=(0, 1)))} .. {_vec(pos.max(axis=(0, 1)))}"
        out.append(Check("formation: inside the geofence", inside, f"desired positions span {span} m"))
    return out


def _vec(x: np.ndarray) -> str:
    return "[" + ", ".join(f"{c:.1f}" for c in x) + "]"
