"""What a vehicle does with each message it receives: dispatch (``_handle``, by message type),
commands (COMMAND_LONG / COMMAND_INT: arm, modes, message intervals, requested messages,
takeoff, land) and their COMMAND_ACKs, legacy SET_MODE, the parameter protocol, TIMESYNC, and
the setpoints it hands its autopilot.

``FleetCommands`` is a part of ``fleet.Fleet``: it answers through the telemetry part, and the
names annotated below are the fleet's state it reads.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from quadlink.plant.dynamics import PlantParams

from . import frames
from .autopilot import (
    ACCEPTED,
    DENIED,
    FAILED,
    UNSUPPORTED,
    Autopilot,
    Setpoint,
    setpoint_from_attitude_target,
)
from .streams import MAX_RATE_HZ, MSG_NAMES
from .telemetry import FleetTelemetry
from .vehiclelink import VehicleLink


class FleetCommands(FleetTelemetry):
    """Messages in, each handled on the tick it is delivered (after the down-link faults)."""

    plant: PlantParams
    # Messages sent after a command's COMMAND_ACK (``fleet.Fleet._init_tick_state``)
    _after_ack: list[Callable[[], bytes]]

    def _handle(self, v: VehicleLink, m: Any) -> None:
        v.counters.received += 1
        target = getattr(m, "target_system", None)
        component = getattr(m, "target_component", None)
        if target not in (None, 0, v.sysid) or component not in (None, 0, 1):
            v.counters.not_for_us += 1  # another system, or another component of ours
            return
        handler = _HANDLERS.get(m.get_type())
        if handler is None:
            return
        try:
            handler(self, v, m)
        except (ValueError, TypeError, OverflowError, AttributeError, KeyError):
            # A decodable message with values no handler expected (NaN where an integer
            # goes, an out-of-range enum, ...): counted, never fatal for the vehicle.
            v.counters.nonsense += 1

    def _ack(self, v: VehicleLink, m: Any, command: int, result: int) -> None:
        self._send(
            v,
            v.encode(v.mav.command_ack_send, command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()),
        )

    def _command(self, v: VehicleLink, m: Any) -> None:
        ap = self.autopilots[v.sysid - 1]
        i = v.sysid - 1
        landed = bool(self.state.landed[i])
        c = int(m.command)
        params = [float(getattr(m, f"param{k}", math.nan)) for k in range(1, 8)]
        if m.get_type() == "COMMAND_INT":
            params[4], params[5] = float(m.x), float(m.y)
            params[6] = float(m.z)
        result = UNSUPPORTED
        if c == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            # PX4 and ArduPilot take 1 (arm) or 0 (disarm) only: NaN here is not "absent", and
            # reading it as "not >= 0.5" disarmed a landed vehicle on a fuzzer's frame.
            if params[0] in (0.0, 1.0):
                result = ap.arm(params[0] == 1.0, landed, force=params[1] == 21196.0, t=self.t)
            else:
                result = DENIED
        elif c == mav.MAV_CMD_DO_SET_MODE:
            result = self._set_mode(ap, params[0], params[1], params[2], landed)
        elif c == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(v, params[0], params[1])
        elif c == mav.MAV_CMD_REQUEST_MESSAGE:
            result = self._send_requested(v, params[0])
        elif c == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = self._send_requested(v, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        elif c == mav.MAV_CMD_NAV_TAKEOFF:
            alt = params[6]
            if ap.personality.name == "px4" and math.isfinite(alt):
                alt -= self.cfg.home_alt_m + self.spawn[i, 2]  # PX4 takes AMSL
            result = ap.takeoff(alt if math.isfinite(alt) and alt > 0.3 else math.nan, self.t, landed)
        elif c == mav.MAV_CMD_NAV_LAND:
            result = ap.set_mode(ap.personality.land, self.t, landed) if ap.armed else DENIED
        self._ack(v, m, c, result)
        for encode in self._after_ack:
            self._send(v, encode())
        self._after_ack.clear()

    def _set_mode(self, ap: Autopilot, base: float, main: float, sub: float, landed: bool) -> int:
        if not (math.isfinite(base) and math.isfinite(main)):
            return DENIED
        if not int(base) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return DENIED
        if ap.personality.name == "px4":
            custom = int(main) << 16 | (int(sub) << 24 if math.isfinite(sub) else 0)
        else:
            custom = int(main)
        name = ap.personality.mode_from_custom(custom)
        if name is None and ap.personality.name == "px4" and int(main) == 4:
            name = "AUTO.LOITER"
        return DENIED if name is None else ap.set_mode(name, self.t, landed)

    def _set_interval(self, v: VehicleLink, msg_id: float, interval_us: float) -> int:
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return DENIED
        name = MSG_NAMES.get(int(msg_id))
        if name is None or name not in v.default_rates:
            return UNSUPPORTED
        # Set before the estimate is valid, a gated stream starts once it is (readiness.sends).
        # A stream off is never due (telemetry skips a vehicle none of whose streams is due
        # yet, by the soonest next_due): its schedule waits aside until it is turned on again.
        if interval_us == -1:
            v.intervals[name] = 0.0
            v.pause_stream(name)
        elif interval_us == 0:
            v.intervals[name] = v.default_rates[name]
            v.resume_stream(name)
        elif 1e6 / MAX_RATE_HZ <= interval_us <= 60e6:
            v.intervals[name] = 1e6 / interval_us
            v.resume_stream(name)
            v.next_due[name] = self.t
        else:
            return DENIED  # faster than 250 Hz or slower than a minute: refused, not fatal
        return ACCEPTED

    def _send_requested(self, v: VehicleLink, msg_id: float) -> int:
        if not math.isfinite(msg_id):
            return DENIED
        mid = int(msg_id)
        # Sent after the COMMAND_ACK, as PX4 does.
        if mid == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._after_ack.append(lambda: self._autopilot_version(v))
        elif mid in MSG_NAMES and MSG_NAMES[mid] in v.default_rates:
            name = MSG_NAMES[mid]
            if not self.readiness.sends(name, self.t):
                # Not available yet: PX4's stream cannot send it and says so; ArduPilot accepts
                # the request and sends nothing.
                return FAILED if self.cfg.personality == "px4" else ACCEPTED
            self._after_ack.append(lambda: self._telemetry(v, name))
        else:
            return UNSUPPORTED
        return ACCEPTED

    # ------------------------------------------------------------------ modes, parameters, time
    def _legacy_set_mode(self, v: VehicleLink, m: Any) -> None:
        ap = self.autopilots[v.sysid - 1]
        name = ap.personality.mode_from_custom(int(m.custom_mode))
        if name is not None:
            ap.set_mode(name, self.t, bool(self.state.landed[v.sysid - 1]))

    def _param(self, v: VehicleLink, m: Any) -> None:
        ap = self.autopilots[v.sysid - 1]
        names = list(ap.params)
        kind = m.get_type()
        if kind == "PARAM_REQUEST_LIST":
            for k in range(len(names)):
                self._param_value(v, ap, names, k)
            return
        pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="replace")
        pid = pid.rstrip("\x00")
        if kind == "PARAM_REQUEST_READ":
            k = names.index(pid) if pid in names else int(m.param_index)
            if 0 <= k < len(names):
                self._param_value(v, ap, names, k)
            return
        value = float(m.param_value)
        integer_type = int(m.param_type) not in (mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_REAL64)
        if integer_type and ap.personality.name == "px4":
            value = float(struct.unpack("<i", struct.pack("<f", value))[0])  # PX4 sends ints bytewise
        lo, hi = ap.personality.bounds.get(pid, (-math.inf, math.inf))
        if pid in names and math.isfinite(value) and lo <= value <= hi:
            ap.params[pid] = value
        elif pid in names:
            v.counters.nonsense += 1  # out of range: refused, the old value is reported back
        if pid in names:
            self._param_value(v, ap, names, names.index(pid))

    def _param_value(self, v: VehicleLink, ap: Autopilot, names: list[str], k: int) -> None:
        name = names[k]
        value = ap.params[name]
        kind = mav.MAV_PARAM_TYPE_REAL32
        if name in ap.personality.int_params:
            kind = mav.MAV_PARAM_TYPE_INT32
            if ap.personality.name == "px4":  # the int's bytes in the float field
                value = struct.unpack("<f", struct.pack("<i", round(value)))[0]
        self._send(v, v.encode(v.mav.param_value_send, name.encode(), value, kind, len(names), k))

    def _timesync(self, v: VehicleLink, m: Any) -> None:
        if int(m.tc1) == 0:
            self._send(v, v.encode(v.mav.timesync_send, v.clock_ns(self.t), int(m.ts1)))

    # ------------------------------------------------------------------ setpoints
    def _attitude_target(self, v: VehicleLink, m: Any) -> None:
        sp = setpoint_from_attitude_target(m, self.t)
        if sp is None:
            v.counters.nonsense += 1
            return
        self.autopilots[v.sysid - 1].on_setpoint(sp)

    def _position_target(self, v: VehicleLink, m: Any) -> None:
        values = (float(m.x), float(m.y), float(m.z))
        position_ignored = int(m.type_mask) & 0b111  # velocity/acceleration-only: not supported
        if (
            int(m.coordinate_frame) != mav.MAV_FRAME_LOCAL_NED
            or position_ignored
            or not all(math.isfinite(c) for c in values)
        ):
            v.counters.nonsense += 1
            return
        pos = frames.vec_ned_to_enu(np.array(values)) + self.spawn[v.sysid - 1]
        self.autopilots[v.sysid - 1].on_setpoint(Setpoint("position", self.t, pos_enu=tuple(pos)))

    def _actuator_target(self, v: VehicleLink, m: Any) -> None:
        c = [float(x) for x in m.controls]
        if int(m.group_mlx) != 0 or not all(math.isfinite(x) and -1.0 <= x <= 1.0 for x in c[:4]):
            v.counters.nonsense += 1
            return
        # Normalized roll, pitch, yaw torque (FRD) and thrust; full scale is what the rotors
        # can make: 2 d f_max on roll and pitch, yaw from the torque coefficient.
        i = v.sysid - 1
        p = self.plant
        scale_rp = 2.0 * p.arm[i] * p.rotor_max[i]
        scale_y = 4.0 * p.yaw_per_thrust[i] * p.rotor_max[i]
        torque_flu = (c[0] * scale_rp, -c[1] * scale_rp, -c[2] * scale_y)
        self.autopilots[i].on_setpoint(Setpoint("torque", self.t, torque=torque_flu, thrust=max(0.0, c[3])))

    # ------------------------------------------------------------------ answers
    def _autopilot_version(self, v: VehicleLink) -> bytes:
        caps = (
            mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        )
        return v.encode(
            v.mav.autopilot_version_send,
            caps,
            self.autopilots[v.sysid - 1].personality.version,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            v.sysid,
            [0] * 18,
        )


_HANDLERS: dict[str, Callable[[FleetCommands, VehicleLink, Any], None]] = {
    "COMMAND_LONG": FleetCommands._command,
    "COMMAND_INT": FleetCommands._command,
    "SET_MODE": FleetCommands._legacy_set_mode,
    "PARAM_REQUEST_LIST": FleetCommands._param,
    "PARAM_REQUEST_READ": FleetCommands._param,
    "PARAM_SET": FleetCommands._param,
    "TIMESYNC": FleetCommands._timesync,
    "SET_ATTITUDE_TARGET": FleetCommands._attitude_target,
    "SET_POSITION_TARGET_LOCAL_NED": FleetCommands._position_target,
    "SET_ACTUATOR_CONTROL_TARGET": FleetCommands._actuator_target,
}
