"""The MAVLink side of ``quadlink companion``: a two-link proxy, as mavlink-router would be on
a companion computer, plus the few messages the companion itself reads and writes (what it
makes of those it reads: ``proxy_messages``).

Everything from the listen side (``quadlink fly``, a ground station, any pymavlink script) is
forwarded to the vehicle byte for byte, and everything from the vehicle is forwarded back,
so a client arms, switches modes and reads parameters through the companion as if it spoke
to the vehicle. The exceptions, and why:

- SET_ATTITUDE_TARGET from the listen side is consumed: it is the companion's setpoint
  (q rotates LOCAL_NED into BODY_FRD, thrust normalized 0..1), never seen by the vehicle.
- SET_MESSAGE_INTERVAL from the listen side for the attitude stream the companion runs on is
  rewritten so that the vehicle never sends it slower than the loop rate (``quadlink fly``
  asks for 50 Hz, which would starve a 250 Hz loop); what the client asked for is honoured on
  the way back by forwarding that stream to it at its own requested interval.
- COMMAND_ACKs addressed to the companion (its own commands) are not forwarded, so a client
  waiting for the answer to its own SET_MESSAGE_INTERVAL is not answered by ours.

The companion speaks as (vehicle sysid, MAV_COMP_ID_ONBOARD_COMPUTER), the identity of a
companion computer on the vehicle, distinct from a ground-side quadlink (sysid 255).
Limits: packets pymavlink cannot decode (unknown message ids, bad CRC) are dropped rather
than forwarded, and a signed link is not supported (rewritten commands would lose their
signatures).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mav

from quadlink.mavlink.link import Link

from .codec import Attitude, attitude_of
from .modes import AP_LOITER, PX4_AUTO_MAIN, PX4_LOITER_SUB
from .proxy_messages import (
    AttitudeSetpoint,
    VehicleStatus,
    _custom_mode_of,
    attitude_setpoint_of,
    hold_custom_mode,
    land_custom_mode,
)

Array = NDArray[np.float64]

COMPANION_COMPONENT = mav.MAV_COMP_ID_ONBOARD_COMPUTER
ATTITUDE_STREAM = mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION  # the message the loop is clocked by
ACTUATOR_GROUP = 0  # SET_ACTUATOR_CONTROL_TARGET group 0: roll, pitch, yaw torque, thrust


class Proxy:
    """The vehicle link and the listen link, forwarding between them.

    ``poll()`` drains both and returns, in order, the setpoints the listen side sent and the
    attitude samples the vehicle sent (the companion's clock); everything else is forwarded
    and, where the companion needs it, noted in ``status``, ``on_ground`` and ``acks``.
    """

    def __init__(
        self,
        vehicle_url: str,
        listen_url: str,
        loop_rate_hz: float,
        target_system: int | None = None,
    ) -> None:
        self.vehicle = Link(vehicle_url)
        try:
            self.listen = Link(listen_url)
        except BaseException:
            self.vehicle.close()
            raise
        self.interval_us = round(1e6 / loop_rate_hz)
        self.expected_sysid = target_system
        self.status: VehicleStatus | None = None
        self.on_ground: bool | None = None  # EXTENDED_SYS_STATE; None: not reported
        self.acks: dict[int, int] = {}  # command -> MAV_RESULT of the companion's own commands
        self.setpoints_refused = 0
        self.forwarded_up = 0  # listen side -> vehicle
        self.forwarded_down = 0  # vehicle -> listen side
        # The attitude stream as the client asked for it: None (never asked: forward all),
        # -1 (switched off), or an interval [us] to thin the forwarded stream to.
        self._client_interval_us: int | None = None
        self._last_forwarded_ms = -(1 << 40)
        # (sys, comp, command) of a client's pending arm or mode request -> what it changes.
        self._client_requests: dict[tuple[int, int, int], tuple[str, int]] = {}
        self._rewriter = mav.MAVLink(None)

    # ------------------------------------------------------------------ lifecycle
    def fds(self) -> list[int]:
        return [self.vehicle.fileno(), self.listen.fileno()]

    def close(self) -> None:
        self.vehicle.close()
        self.listen.close()

    @property
    def sysid(self) -> int | None:
        return self.status.sysid if self.status is not None else self.expected_sysid

    # ------------------------------------------------------------------ draining
    def poll_listen(self) -> list[AttitudeSetpoint]:
        """Read the listen side: setpoints out, everything else on to the vehicle."""
        out: list[AttitudeSetpoint] = []
        for m in self.listen.recv():
            kind = m.get_type()
            if kind == "SET_ATTITUDE_TARGET":
                if self.sysid is not None and int(m.target_system) not in (0, self.sysid):
                    self._to_vehicle(m.get_msgbuf())  # meant for another system behind us
                    continue
                sp = attitude_setpoint_of(m)
                if sp is None:
                    self.setpoints_refused += 1
                else:
                    out.append(sp)
                continue
            if kind in ("COMMAND_LONG", "COMMAND_INT"):
                self._note_client_command(m)
                if kind == "COMMAND_LONG" and int(m.command) == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                    rewritten = self._rewrite_interval(m)
                    if rewritten is not None:
                        self._to_vehicle(rewritten)
                        continue
            self._to_vehicle(m.get_msgbuf())
        return out

    def poll_vehicle(self) -> list[Attitude]:
        """Read the vehicle side: attitude samples out (still forwarded), the rest forwarded."""
        out: list[Attitude] = []
        for m in self.vehicle.recv():
            kind = m.get_type()
            src = m.get_srcSystem()
            if kind == "HEARTBEAT":
                self._heartbeat(m)
            elif kind == "COMMAND_ACK" and self._ack_is_ours(m):
                self.acks[int(m.command)] = int(m.result)
                continue
            elif self.status is None or src != self.status.sysid:
                pass  # another system on the vehicle's link: only forwarded
            elif kind == "COMMAND_ACK":
                self._client_ack(m)
            elif kind == "EXTENDED_SYS_STATE":
                self.on_ground = int(m.landed_state) == mav.MAV_LANDED_STATE_ON_GROUND
            elif kind == "ATTITUDE_QUATERNION" and m.get_srcComponent() == mav.MAV_COMP_ID_AUTOPILOT1:
                att = attitude_of(m)
                if att is not None:
                    out.append(att)
                if not self._forward_attitude(int(m.time_boot_ms)):
                    continue
            self._to_listen(m.get_msgbuf())
        return out

    def _to_vehicle(self, data: bytes | bytearray) -> None:
        self.vehicle.conn.write(bytes(data))
        self.forwarded_up += 1

    def _to_listen(self, data: bytes | bytearray) -> None:
        self.listen.conn.write(bytes(data))
        self.forwarded_down += 1

    def _heartbeat(self, m: Any) -> None:
        if m.get_srcComponent() != mav.MAV_COMP_ID_AUTOPILOT1 or m.type in (
            mav.MAV_TYPE_GCS,
            mav.MAV_TYPE_ONBOARD_CONTROLLER,
        ):
            return  # a ground station, a camera, another companion: not the vehicle
        sysid = m.get_srcSystem()
        if self.expected_sysid is not None and sysid != self.expected_sysid:
            return
        if self.status is not None and sysid != self.status.sysid:
            return  # the first autopilot heard is the one the companion flies
        if self.status is None:
            # From now on the companion speaks as a computer on this vehicle.
            self.vehicle.conn.mav.srcSystem = sysid
            self.vehicle.conn.mav.srcComponent = COMPANION_COMPONENT
        self.status = VehicleStatus(
            sysid,
            int(m.autopilot),
            bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED),
            int(m.custom_mode),
        )

    def _ack_is_ours(self, m: Any) -> bool:
        return (
            self.status is not None
            and int(getattr(m, "target_system", 0)) == self.status.sysid
            and int(getattr(m, "target_component", 0)) == COMPANION_COMPONENT
        )

    # ------------------------------------------------------------------ the client's requests
    def _note_client_command(self, m: Any) -> None:
        """Remember a client's arm or mode request, so that its ACK tells the new state at
        once (the HEARTBEAT that confirms it may be a second away, too late to start or
        reset the law)."""
        c = int(m.command)
        autopilot = self.status.autopilot if self.status is not None else mav.MAV_AUTOPILOT_PX4
        change: tuple[str, int] | None = None
        if c == mav.MAV_CMD_COMPONENT_ARM_DISARM and math.isfinite(m.param1):
            change = ("armed", int(float(m.param1) >= 0.5))
        elif c == mav.MAV_CMD_DO_SET_MODE and math.isfinite(m.param1):
            if int(m.param1) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                mode = _custom_mode_of(autopilot, float(m.param2), float(m.param3))
                change = ("mode", mode) if mode is not None else None
        elif c == mav.MAV_CMD_NAV_LAND:
            change = ("mode", land_custom_mode(autopilot))
        if change is not None:
            self._client_requests[(m.get_srcSystem(), m.get_srcComponent(), c)] = change

    def _client_ack(self, m: Any) -> None:
        key = (int(getattr(m, "target_system", 0)), int(getattr(m, "target_component", 0)), int(m.command))
        change = self._client_requests.get(key)
        if change is None or int(m.result) == mav.MAV_RESULT_IN_PROGRESS:
            return
        del self._client_requests[key]
        if int(m.result) != mav.MAV_RESULT_ACCEPTED or self.status is None:
            return
        s = self.status
        what, value = change
        if what == "armed":
            self.status = VehicleStatus(s.sysid, s.autopilot, bool(value), s.custom_mode)
        else:
            self.status = VehicleStatus(s.sysid, s.autopilot, s.armed, value)

    def _rewrite_interval(self, m: Any) -> bytes | None:
        """A client's SET_MESSAGE_INTERVAL for the loop's stream, made no slower than the
        loop; None for any other message id (forwarded as it is)."""
        if not (math.isfinite(m.param1) and int(m.param1) == ATTITUDE_STREAM):
            return None
        asked = float(m.param2)
        if asked == -1:
            self._client_interval_us = -1
        elif asked == 0 or not math.isfinite(asked):
            self._client_interval_us = None
        else:
            self._client_interval_us = max(1, round(asked))
        wire = self.interval_us if asked <= 0 or not math.isfinite(asked) else min(asked, self.interval_us)
        params = [float(getattr(m, f"param{k}")) for k in range(1, 8)]
        params[1] = float(wire)
        new = mav.MAVLink_command_long_message(
            int(m.target_system), int(m.target_component), int(m.command), int(m.confirmation), *params
        )
        # Re-encoded in the client's name and sequence, as if it had asked for this itself.
        enc = self._rewriter
        enc.srcSystem, enc.srcComponent, enc.seq = m.get_srcSystem(), m.get_srcComponent(), m.get_seq()
        return bytes(new.pack(enc))

    def _forward_attitude(self, stamp_ms: int) -> bool:
        """Whether this sample of the loop's stream goes on to the client (at its own rate)."""
        want = self._client_interval_us
        if want is None:
            return True
        if want < 0:
            return False
        # 10 % slack: the vehicle's samples sit on its tick grid, not on the client's period.
        if stamp_ms - self._last_forwarded_ms >= 0.9 * want / 1000.0 or stamp_ms < self._last_forwarded_ms:
            self._last_forwarded_ms = stamp_ms
            return True
        return False

    # ------------------------------------------------------------------ the companion's own messages
    def send_controls(self, stamp_ms: int, controls: Array) -> None:
        """SET_ACTUATOR_CONTROL_TARGET group 0: controls = (roll, pitch, yaw) torque normalized
        -1..1 in FRD, thrust 0..1. time_usec is the answered attitude's time_boot_ms * 1000,
        which a lockstep simulator reads as the echo of its telemetry."""
        if self.status is None:
            return
        c = [float(x) for x in controls[:4]] + [0.0] * 4
        self.vehicle.send(
            mav.MAVLink_set_actuator_control_target_message(
                int(stamp_ms) * 1000, ACTUATOR_GROUP, self.status.sysid, mav.MAV_COMP_ID_AUTOPILOT1, c
            )
        )

    def command(self, command: int, *params: float) -> None:
        """COMMAND_LONG to the vehicle's autopilot; its ACK lands in ``acks[command]``."""
        if self.status is None:
            return
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.acks.pop(command, None)
        self.vehicle.send(
            mav.MAVLink_command_long_message(
                self.status.sysid, mav.MAV_COMP_ID_AUTOPILOT1, command, 0, *p[:7]
            )
        )

    def request_attitude_stream(self) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: the loop's stream at the loop rate."""
        self.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, ATTITUDE_STREAM, float(self.interval_us))

    def land(self) -> None:
        """MAV_CMD_NAV_LAND where the vehicle is (NaN: current yaw and position)."""
        nan = math.nan
        self.command(mav.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, nan, nan, nan, nan)

    def hold(self) -> None:
        """Position hold: AUTO.LOITER on PX4 (main 4, sub 3), LOITER on ArduPilot."""
        flag = float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if self.status is not None and not self.status.px4:
            self.command(mav.MAV_CMD_DO_SET_MODE, flag, AP_LOITER)
        else:
            self.command(mav.MAV_CMD_DO_SET_MODE, flag, PX4_AUTO_MAIN, PX4_LOITER_SUB)

    def heartbeat(self) -> None:
        """The companion's own HEARTBEAT (an onboard controller), to the vehicle only."""
        if self.status is None:
            return
        self.vehicle.send(
            mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3
            )
        )

    def note_mode(self, custom_mode: int) -> None:
        """Take a mode change the vehicle acknowledged to the companion (its HEARTBEAT says
        so up to a second later)."""
        s = self.status
        if s is not None:
            self.status = VehicleStatus(s.sysid, s.autopilot, s.armed, custom_mode)


# For the companion, which keeps pymavlink out of its own imports.
MAV_CMD_NAV_LAND = mav.MAV_CMD_NAV_LAND
MAV_CMD_DO_SET_MODE = mav.MAV_CMD_DO_SET_MODE
MAV_CMD_SET_MESSAGE_INTERVAL = mav.MAV_CMD_SET_MESSAGE_INTERVAL
MAV_RESULT_ACCEPTED = mav.MAV_RESULT_ACCEPTED
MAV_RESULT_IN_PROGRESS = mav.MAV_RESULT_IN_PROGRESS

__all__ = [
    "ATTITUDE_STREAM",
    "COMPANION_COMPONENT",
    "AttitudeSetpoint",
    "Proxy",
    "VehicleStatus",
    "attitude_setpoint_of",
    "hold_custom_mode",
    "land_custom_mode",
]
