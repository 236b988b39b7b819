"""One vehicle's MAVLink session: who it is, what it reports, and the commands, parameters
and streams quadlink asks of it, with the PX4 and ArduPilot differences kept here.

A session never blocks: ``handle()`` takes each message as the flight loop drains the link,
and requests (commands, parameter reads and writes) are ``Pending`` objects that resolve as
their answers arrive or are retried, then time out.
"""

from __future__ import annotations

import contextlib
import math
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from quadlink.mavlink.link import Link, command_name, result_name

from . import modes, signing
from .codec import Attitude, Geodetic, Position, attitude_of, global_of, home_of, position_of
from .modes import AP_GUIDED, AP_LOITER, ARDUPILOT, PX4, PX4_AUTO_MAIN, PX4_LOITER_SUB, PX4_OFFBOARD_MAIN
from .trust import PositionGate, SenderTracks, StampTrack, implausible_attitude

AUTOPILOTS = {mav.MAV_AUTOPILOT_PX4: PX4, mav.MAV_AUTOPILOT_ARDUPILOTMEGA: ARDUPILOT}

COMMAND_RETRY_S = 0.5  # as MAVSDK: a command unanswered for 0.5 s is sent again ...
# ... up to 6 times in all: MAVSDK's 4 fail one command in 800 on a link losing 10 % each way
COMMAND_TRIES = 6
SETUP_TRIES = 10  # stream set-up, with the vehicle's heartbeats already in: 5 s of patience


@dataclass
class Pending:
    """A request on its way: resolved by an answer, or failed when its tries run out."""

    what: str
    message: Any
    sent_wall: float
    tries: int = 1
    max_tries: int = COMMAND_TRIES  # or more where the vehicle is known to be alive
    done: bool = False
    ok: bool = False
    result: int | None = None  # MAV_RESULT of a command
    value: float | None = None  # a parameter's value
    error: str = ""

    def resolve(self, ok: bool, error: str = "") -> None:
        self.done, self.ok, self.error = True, ok, error


@dataclass
class Heartbeat:
    sysid: int
    compid: int
    autopilot: str  # px4 | ardupilot | other
    vehicle_type: int
    base_mode: int
    custom_mode: int
    system_status: int
    wall: float

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)


@dataclass
class Telemetry:
    """The newest of each stream, and when (wall clock) each arrived."""

    position: Position | None = None
    attitude: Attitude | None = None
    position_wall: float = 0.0
    attitude_wall: float = 0.0
    global_position: Geodetic | None = None
    home: Geodetic | None = None
    battery_remaining: int | None = None  # %, -1 or None: not reported
    battery_voltage_v: float | None = None
    landed_state: int | None = None
    position_stamps: deque[int] = field(default_factory=lambda: deque(maxlen=64))
    prearm_ok: bool | None = None  # SYS_STATUS's pre-arm check bit; None: not reported
    ekf_flags: int | None = None  # ArduPilot's EKF_STATUS_REPORT flags; None: not reported

    def position_rate_hz(self) -> float:
        """LOCAL_POSITION_NED's rate in the vehicle's own time (any speed-up, lockstep)."""
        s = self.position_stamps
        if len(s) < 5 or s[-1] <= s[0]:
            return 0.0
        return (len(s) - 1) * 1000.0 / (s[-1] - s[0])


class Session:
    """The session with one vehicle on one link."""

    def __init__(self, name: str, link: Link, autopilot: str = "auto", sysid: int | None = None) -> None:
        self.name = name
        self.link = link
        self.expected_autopilot = autopilot
        self.expected_sysid = sysid
        self.heartbeat: Heartbeat | None = None
        self.telemetry = Telemetry()
        self.params: dict[str, float] = {}
        self.statustext: deque[str] = deque(maxlen=20)
        self._pending: list[Pending] = []
        self.new_position = False  # a LOCAL_POSITION_NED with a newer stamp arrived
        self.lag_samples: deque[float] = deque(maxlen=16)  # TIMESYNC loop lag [s]
        self._timesync_sent: dict[int, float] = {}
        self.scenario_t0_ms: int | None = None  # when a simulator's disturbances started
        # What the link said that was not believed (trust.py), by reason, and lines for the
        # flight to report; a reboot and a second talker on the system id, latched.
        self.refused: dict[str, int] = {}
        self.alerts: deque[str] = deque(maxlen=64)
        self.rebooted = False
        self.position_reboots = 0  # reboots the position stream confirmed ...
        self.positions_since_reboot = 0  # ... and the positions taken since the newest
        self.conflict = False
        self.heartbeats: deque[Heartbeat] = deque(maxlen=4)  # the newest few, oldest first
        self._stamps = {"position": StampTrack(), "attitude": StampTrack()}
        self._positions = PositionGate()
        self._senders: dict[tuple[int, int], SenderTracks] = {}
        self._alerted: dict[str, float] = {}
        link.on_refused = self._refused_packet

    # ------------------------------------------------------------------ who it is
    @property
    def sysid(self) -> int:
        return self.heartbeat.sysid if self.heartbeat else (self.expected_sysid or 1)

    @property
    def autopilot(self) -> str:
        return self.heartbeat.autopilot if self.heartbeat else self.expected_autopilot

    @property
    def armed(self) -> bool:
        return self.heartbeat is not None and self.heartbeat.armed

    @property
    def in_offboard(self) -> bool:
        """In the mode that follows our setpoints: OFFBOARD (PX4), GUIDED[_NOGPS] (ArduPilot)."""
        hb = self.heartbeat
        return hb is not None and modes.follows_setpoints(hb.autopilot, hb.base_mode, hb.custom_mode)

    @property
    def confirmed_disarmed(self) -> bool:
        """Disarmed by its two newest heartbeats, and no second talker on its id: one
        heartbeat (or a spoofer's) is not enough to stop telling a vehicle to land."""
        hbs = list(self.heartbeats)[-2:]
        return len(hbs) == 2 and not any(h.armed for h in hbs) and not self.conflict

    @property
    def left_offboard(self) -> bool:
        """Out of offboard by its two newest heartbeats (a single spoofed one is not a pilot)."""
        hbs = list(self.heartbeats)[-2:]
        # With a second talker on its id, no heartbeat says who took it: it stays ours to land
        return (
            len(hbs) == 2
            and not self.conflict
            and not any(modes.follows_setpoints(h.autopilot, h.base_mode, h.custom_mode) for h in hbs)
        )

    @property
    def mode_name(self) -> str:
        hb = self.heartbeat
        return "-" if hb is None else modes.mode_name(hb.autopilot, hb.base_mode, hb.custom_mode)

    # ------------------------------------------------------------------ messages in
    def handle(self, m: Any, wall: float | None = None) -> None:
        """Take one message from the link (messages of other systems are ignored)."""
        kind = m.get_type()
        src = m.get_srcSystem()
        wall = time.monotonic() if wall is None else wall
        if kind == "HEARTBEAT":
            self._heartbeat(m, wall)
            return
        if self.heartbeat is None or src != self.heartbeat.sysid:
            return
        if m.get_srcComponent() != self.heartbeat.compid:
            # a camera, a gimbal, a companion computer (or a forger) on the vehicle's system:
            # not the autopilot, whose state is what is flown on
            self._refuse("telemetry from another component", f"component {m.get_srcComponent()}", wall)
            return
        self._sequence(m, wall)
        handler = _HANDLERS.get(kind)
        if handler is not None:
            handler(self, m, wall)

    def _heartbeat(self, m: Any, wall: float) -> None:
        if m.get_srcComponent() != mav.MAV_COMP_ID_AUTOPILOT1 or m.type in (
            mav.MAV_TYPE_GCS,
            mav.MAV_TYPE_ONBOARD_CONTROLLER,
        ):
            return  # a ground station, a camera, a companion computer: not the vehicle
        if self.expected_sysid is not None and m.get_srcSystem() != self.expected_sysid:
            return
        if self.heartbeat is not None and m.get_srcSystem() != self.heartbeat.sysid:
            return  # the first autopilot that spoke is the one this session flies
        if self.heartbeat is not None:
            self._sequence(m, wall)
        self.heartbeat = Heartbeat(
            m.get_srcSystem(),
            m.get_srcComponent(),
            AUTOPILOTS.get(m.autopilot, f"autopilot {m.autopilot}"),
            m.type,
            m.base_mode,
            m.custom_mode,
            m.system_status,
            wall,
        )
        self.heartbeats.append(self.heartbeat)

    # ------------------------------------------------------------------ what is believed
    def alert(self, key: str, text: str, wall: float, every_s: float = 5.0) -> None:
        """A line for the flight's events, at most once every every_s per kind."""
        if wall - self._alerted.get(key, -math.inf) >= every_s:
            self._alerted[key] = wall
            self.alerts.append(text)

    def _refuse(self, what: str, why: str, wall: float) -> None:
        self.refused[what] = self.refused.get(what, 0) + 1
        self.alert(f"refused {what}", f"refused {what}: {why} ({self.refused[what]} so far)", wall)

    def _refused_packet(self, verdict: str) -> None:
        """A packet the link refused for its signature: never decoded into state."""
        self._refuse(f"signing: {verdict}", SIGNING_WHY.get(verdict, verdict), time.monotonic())

    def _sequence(self, m: Any, wall: float) -> None:
        key = (m.get_srcSystem(), m.get_srcComponent())
        tracks = self._senders.setdefault(key, SenderTracks())
        if tracks.see(m.get_seq(), wall):
            self.conflict = True
            self.alert(
                "conflict",
                f"a second talker uses system {key[0]} component {key[1]} (sequence numbers interleave): "
                "its state cannot be trusted (sign the link)",
                wall,
                every_s=1e9,
            )

    def _stamp(
        self, stream: str, raw_ms: int, wall: float, believed: Callable[[int], bool] | None = None
    ) -> int | None:
        """The unwrapped stamp to take, or None (a duplicate, a jump not yet confirmed, or a
        next stamp whose message ``believed`` refuses: that one leaves the clock as it was,
        or a NaN frame stamped a tick ahead would make the genuine report of that tick a
        duplicate, and a lockstep fleet wait for a setpoint that never comes)."""
        track = replace(self._stamps[stream])
        outliers = track.outliers
        verdict, stamp = track.accept(raw_ms)
        if verdict == "new" and believed is not None and not believed(stamp):
            return None
        self._stamps[stream] = track
        if track.outliers > outliers:  # a jump the next stamp did not confirm: one bad stamp
            self._refuse(f"{stream} stamp", f"time_boot_ms {track.last_outlier} ms off its clock", wall)
        if verdict in ("old", "held"):
            return None
        if verdict == "reboot" and stream == "position":
            # per reboot, on the position stream's own word (the attitude stream may confirm
            # first, while the newest position is still the old timeline's)
            self.position_reboots += 1
            self.positions_since_reboot = 0
            self._positions.forget()
        if verdict == "reboot" and not self.rebooted:
            self.rebooted = True
            self.alert("reboot", f"rebooted: its clock went back to {raw_ms / 1000.0:.1f} s", wall, 1e9)
        return stamp

    def _position(self, m: Any, wall: float) -> None:
        p = position_of(m)
        judged: list[tuple[str, str]] = []

        def believed(stamp_ms: int) -> bool:
            judged.append(self._positions.judge(stamp_ms * 1e-3, p.pos_local_enu, p.vel_enu))
            return judged[-1][0] != "refuse"

        stamp = self._stamp("position", m.time_boot_ms, wall, believed)
        if stamp is not None and not judged:  # a reboot or a resumed link: judged on the new timeline
            judged.append(self._positions.judge(stamp * 1e-3, p.pos_local_enu, p.vel_enu))
        if judged and judged[0][0] == "refuse":
            self._refuse("LOCAL_POSITION_NED", judged[0][1], wall)
            return
        if stamp is None:
            return
        verdict = judged[0][0]
        if verdict == "reset":
            text = "its position estimate jumped and held: taken as an estimator reset"
            self.alert("reset", text, wall, 1.0)
        p = Position(stamp, p.pos_local_enu, p.vel_enu)
        self.telemetry.position = p
        self.telemetry.position_wall = wall
        self.telemetry.position_stamps.append(p.stamp_ms)
        self.new_position = True
        self.positions_since_reboot += 1

    def _attitude(self, m: Any, wall: float) -> None:
        quaternion = m.get_type() == "ATTITUDE_QUATERNION"
        q = (m.q1, m.q2, m.q3, m.q4) if quaternion else None
        euler = None if quaternion else (m.roll, m.pitch, m.yaw)
        rates = np.array([m.rollspeed, m.pitchspeed, m.yawspeed], dtype=np.float64)
        why = implausible_attitude(q, rates, euler)
        if why:
            self._refuse(m.get_type(), why, wall)
            return
        stamp = self._stamp("attitude", m.time_boot_ms, wall)
        a = attitude_of(m) if stamp is not None else None
        if a is not None:
            self.telemetry.attitude = Attitude(stamp, a.euler_enu_flu, a.euler_rates)  # type: ignore[arg-type]
            self.telemetry.attitude_wall = wall

    def _global(self, m: Any, wall: float) -> None:
        g = global_of(m)
        if (m.lat != 0 or m.lon != 0) and _on_earth(g):
            self.telemetry.global_position = g

    def _home(self, m: Any, wall: float) -> None:
        h = home_of(m)
        if not _on_earth(h):
            self._refuse("HOME_POSITION", f"lat {h.lat_deg:g}, lon {h.lon_deg:g}, alt {h.alt_m:g} m", wall)
            return
        self.telemetry.home = h

    def _sys_status(self, m: Any, wall: float) -> None:
        bit = mav.MAV_SYS_STATUS_PREARM_CHECK
        if int(m.onboard_control_sensors_present) & bit:
            self.telemetry.prearm_ok = bool(int(m.onboard_control_sensors_health) & bit)
        self.telemetry.battery_remaining = int(m.battery_remaining)
        self.telemetry.battery_voltage_v = m.voltage_battery / 1000.0 if m.voltage_battery != 0xFFFF else None

    def _ekf_status(self, m: Any, wall: float) -> None:
        self.telemetry.ekf_flags = int(m.flags)

    def _ext_state(self, m: Any, wall: float) -> None:
        self.telemetry.landed_state = int(m.landed_state)

    def _statustext(self, m: Any, wall: float) -> None:
        text = m.text if isinstance(m.text, str) else bytes(m.text).decode(errors="replace")
        text = text.rstrip("\x00")
        self.statustext.append(text)
        if text.startswith("scenario t0 ") and text.endswith(" ms"):  # sitl_mock's scenario clock
            with contextlib.suppress(ValueError):
                self.scenario_t0_ms = int(text[12:-3])

    def _ack(self, m: Any, wall: float) -> None:
        for p in self._pending:
            if not p.done and p.what == f"command {m.command}":
                if m.result == mav.MAV_RESULT_IN_PROGRESS:
                    p.sent_wall = wall  # alive: wait on
                    continue
                p.result = int(m.result)
                ok = m.result == mav.MAV_RESULT_ACCEPTED
                p.resolve(ok, "" if ok else f"{command_name(m.command)}: {result_name(m.result)}")

    def _param_value(self, m: Any, wall: float) -> None:
        name = m.param_id if isinstance(m.param_id, str) else bytes(m.param_id).decode(errors="replace")
        name = name.rstrip("\x00")
        value = float(m.param_value)
        if self.autopilot == PX4 and m.param_type in _INT_TYPES:
            value = float(struct.unpack("<i", struct.pack("<f", value))[0])  # PX4: int bytes in the float
        self.params[name] = value
        for p in self._pending:
            if not p.done and p.what == f"param {name}":
                p.value = value
                p.resolve(True)

    def _timesync(self, m: Any, wall: float) -> None:
        # Our TIMESYNC carries the newest telemetry stamp we hold (in the vehicle's own
        # clock) as ts1; the reply's tc1 is the vehicle's clock when the request arrived. The
        # difference is how far the vehicle's time runs ahead of the state we act on: the
        # telemetry's way up plus the setpoint's way down, in vehicle time, at any speed-up.
        if m.tc1 == 0 or m.ts1 not in self._timesync_sent:
            return
        self._timesync_sent.pop(m.ts1)
        lag = (m.tc1 - m.ts1) * 1e-9
        if -0.5 < lag < 5.0:
            self.lag_samples.append(max(0.0, lag))

    # ------------------------------------------------------------------ requests
    def poll(self, wall: float | None = None) -> None:
        """Retry requests that got no answer; fail those out of tries."""
        wall = time.monotonic() if wall is None else wall
        for p in self._pending:
            if p.done or wall - p.sent_wall < COMMAND_RETRY_S:
                continue
            if p.tries >= p.max_tries:
                p.resolve(False, f"{p.what}: no answer after {p.tries} tries")
                continue
            p.tries += 1
            p.sent_wall = wall
            if p.what.startswith("command "):
                p.message.confirmation = min(255, p.tries - 1)
            self.link.send(p.message)
        self._pending = [p for p in self._pending if not p.done]

    def _request(self, what: str, message: Any, tries: int = COMMAND_TRIES) -> Pending:
        p = Pending(what, message, time.monotonic(), max_tries=tries)
        self._pending = [q for q in self._pending if q.what != what]  # a newer request replaces
        self._pending.append(p)
        self.link.send(message)
        return p

    def command(self, command: int, *params: float, tries: int = COMMAND_TRIES) -> Pending:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        msg = mav.MAVLink_command_long_message(self.sysid, 1, command, 0, *p[:7])
        return self._request(f"command {command}", msg, tries)

    def arm(self, on: bool = True, force: bool = False) -> Pending:
        return self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if on else 0.0, 21196.0 if force else 0.0)

    def set_offboard(self) -> Pending:
        if self.autopilot == PX4:
            return self._set_mode(PX4_OFFBOARD_MAIN, 0)
        return self._set_mode(AP_GUIDED, 0)

    def set_hold(self) -> Pending:
        """The autopilot's own position hold: AUTO.LOITER (PX4), LOITER (ArduPilot)."""
        if self.autopilot == PX4:
            return self._set_mode(PX4_AUTO_MAIN, PX4_LOITER_SUB)
        return self._set_mode(AP_LOITER, 0)

    def land(self) -> Pending:
        return self.command(mav.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)

    def takeoff(self, relative_alt_m: float) -> Pending:
        """PX4 takes an AMSL altitude (from home), ArduPilot one above home."""
        alt = relative_alt_m
        home = self.telemetry.home
        if self.autopilot == PX4 and home is not None:
            alt = home.alt_m + relative_alt_m
        return self.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, alt)

    def _set_mode(self, main: int, sub: int) -> Pending:
        return self.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def set_message_interval(self, msg_id: int, hz: float) -> Pending:
        # Asked before the streams are slowed to the control rate: the vehicle's default
        # streams (a simulator running ahead of real time: many times over) can overflow the
        # socket and take the answer with them, so it is asked more patiently than a command.
        return self.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz, tries=SETUP_TRIES)

    def request_message(self, msg_id: int) -> Pending:
        return self.command(mav.MAV_CMD_REQUEST_MESSAGE, msg_id)

    def read_param(self, name: str) -> Pending:
        msg = mav.MAVLink_param_request_read_message(self.sysid, 1, name.encode(), -1)
        return self._request(f"param {name}", msg)

    def write_param(self, name: str, value: float, integer: bool) -> Pending:
        kind = mav.MAV_PARAM_TYPE_INT32 if integer else mav.MAV_PARAM_TYPE_REAL32
        wire = value
        if integer and self.autopilot == PX4:
            wire = struct.unpack("<f", struct.pack("<i", round(value)))[0]
        msg = mav.MAVLink_param_set_message(self.sysid, 1, name.encode(), wire, kind)
        return self._request(f"param {name}", msg)

    def timesync(self, newest_stamp_ms: int) -> None:
        ts1 = int(newest_stamp_ms) * 1_000_000 + len(self._timesync_sent) % 1000
        if len(self._timesync_sent) > 32:
            self._timesync_sent.clear()
        self._timesync_sent[ts1] = time.monotonic()
        self.link.send(mav.MAVLink_timesync_message(0, ts1))

    @property
    def lag_s(self) -> float | None:
        """The median TIMESYNC loop lag [s], or None before the first reply."""
        if not self.lag_samples:
            return None
        return float(sorted(self.lag_samples)[len(self.lag_samples) // 2])


def _on_earth(g: Geodetic) -> bool:
    return (
        abs(g.lat_deg) <= 90.0
        and abs(g.lon_deg) <= 180.0
        and math.isfinite(g.alt_m)
        and -500 < g.alt_m < 10_000
    )


SIGNING_WHY = {
    signing.UNSIGNED: "a packet without a signature (a key is configured)",
    signing.NO_KEY: "a signed packet, and no key is configured to check it",
    signing.BAD_SIGNATURE: "a signature that does not verify with the configured key",
    signing.REPLAYED: "a timestamp not newer than its stream's last accepted (a replay)",
    signing.TOO_OLD: "a timestamp more than a minute behind the link's",
}

_INT_TYPES = {
    mav.MAV_PARAM_TYPE_INT8,
    mav.MAV_PARAM_TYPE_INT16,
    mav.MAV_PARAM_TYPE_INT32,
    mav.MAV_PARAM_TYPE_UINT8,
    mav.MAV_PARAM_TYPE_UINT16,
    mav.MAV_PARAM_TYPE_UINT32,
}

_HANDLERS = {
    "LOCAL_POSITION_NED": Session._position,
    "ATTITUDE_QUATERNION": Session._attitude,
    "ATTITUDE": Session._attitude,
    "GLOBAL_POSITION_INT": Session._global,
    "HOME_POSITION": Session._home,
    "SYS_STATUS": Session._sys_status,
    "EXTENDED_SYS_STATE": Session._ext_state,
    "EKF_STATUS_REPORT": Session._ekf_status,
    "STATUSTEXT": Session._statustext,
    "COMMAND_ACK": Session._ack,
    "PARAM_VALUE": Session._param_value,
    "TIMESYNC": Session._timesync,
}
