"""One vehicle's MAVLink session: who it is, what it reports, and the commands, parameters
and streams quadlink asks of it (``requests``), with the PX4 and ArduPilot differences kept
here.

A session never blocks: ``handle()`` takes each message as the flight loop drains the link,
and requests (commands, parameter reads and writes) are ``Pending`` objects that resolve as
their answers arrive or are retried, then time out.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from quadlink.mavlink.link import Link

from . import modes, signing
from .codec import Attitude, Geodetic, Position, attitude_of, global_of, home_of, position_of
from .modes import ARDUPILOT, PX4
from .requests import Pending, Requests
from .trust import PositionGate, SenderTracks, StampTrack, implausible_attitude
from .vehicle_state import Heartbeat, Telemetry

AUTOPILOTS = {mav.MAV_AUTOPILOT_PX4: PX4, mav.MAV_AUTOPILOT_ARDUPILOTMEGA: ARDUPILOT}


class Session(Requests):
    """The session with one vehicle on one link (its requests: ``requests.Requests``)."""

    def __init__(self, name: str, link: Link, autopilot: str = "auto", sysid: int | None = None) -> None:
        self.name = name
        self.link = link
        self.expected_autopilot = autopilot
        self.expected_sysid = sysid
        self.heartbeat: Heartbeat | None = None
        self.telemetry = Telemetry()
        self.params: dict[str, float] = {}
        self.statustext: deque[str] = deque(maxlen=20)
        self.statustext_count = 0  # ever received: the newest (count - seen) are new to a reader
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
        hbs = self._newest_heartbeats()
        return len(hbs) == 2 and not any(h.armed for h in hbs) and not self.conflict

    def _newest_heartbeats(self) -> tuple[Heartbeat, ...]:
        hbs = self.heartbeats
        return (hbs[-2], hbs[-1]) if len(hbs) >= 2 else tuple(hbs)

    @property
    def left_offboard(self) -> bool:
        """Out of offboard by its two newest heartbeats (a single spoofed one is not a pilot)."""
        hbs = self._newest_heartbeats()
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
        track = self._stamps[stream].copy()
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
        self.statustext_count += 1
        if text.startswith("scenario t0 ") and text.endswith(" ms"):  # sitl_mock's scenario clock
            with contextlib.suppress(ValueError):
                self.scenario_t0_ms = int(text[12:-3])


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
