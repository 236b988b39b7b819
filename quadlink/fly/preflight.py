"""Before anything flies, the IO steps: identify each vehicle, set up its streams, read and
set the parameters that change what a setpoint means, and put it in the world frame. What is
judged of the answers (signing, readiness, the checks before arming) is ``checks``'s."""

from __future__ import annotations

import time

import numpy as np

from quadlink.config.scenario import Scenario
from quadlink.model.frames import geodetic_to_enu

from ..control.constants import GRAVITY
from ..errors import FlightError
from ..mavlink import mav
from ..mavlink.codec import ThrustProfile
from ..mavlink.session import ARDUPILOT, PX4, Pending
from .checks import Check, grouped, not_ready, px4_params, signing_problem, where
from .io import FlightIO
from .vehicle import FlightVehicle

STREAM_CHECK_S = 1.5  # vehicle seconds of telemetry the stream-rate check looks at (0.5 s read a
# 20 %-lossy, 50 +- 25 ms link below half its rate in 1 % of checks: 1.5 s, 0.02 %)
GUID_OPTIONS_THRUST = 8  # ArduPilot: SET_ATTITUDE_TARGET thrust is thrust, not a climb rate
READY_REPORT_S = 5.0  # wall seconds between the lines saying what the readiness wait waits for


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
            what = grouped(waiting)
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
            checks.append(px4_params(v, got))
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
