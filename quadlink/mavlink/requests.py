"""What a session asks of its vehicle: commands with retries, parameter reads and writes,
message intervals and TIMESYNC, with the PX4 and ArduPilot differences of each, and the
answers that resolve them.

A request never blocks: it is a ``Pending`` that resolves as its answer arrives
(COMMAND_ACK, PARAM_VALUE) or fails when its tries run out; ``poll()`` retries the
unanswered. ``Requests`` is the half of ``session.Session`` that asks (a mixin: it sends on
the session's link and reads who the vehicle is from the session).
"""

from __future__ import annotations

import math
import struct
import time
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from quadlink.mavlink.link import Link, command_name, result_name

from .modes import AP_GUIDED, AP_LOITER, PX4, PX4_AUTO_MAIN, PX4_LOITER_SUB, PX4_OFFBOARD_MAIN

if TYPE_CHECKING:
    from .vehicle_state import Telemetry

COMMAND_RETRY_S = 0.5  # as MAVSDK: a command unanswered for 0.5 s is sent again ...
# ... up to 6 times in all: MAVSDK's 4 fail one command in 800 on a link losing 10 % each way
COMMAND_TRIES = 6
SETUP_TRIES = 10  # stream set-up, with the vehicle's heartbeats already in: 5 s of patience
# (and parameters: a pre-flight reads 2-3 a vehicle, and 6 tries over a link losing 20 % each
# way failed one flight of 7 vehicles in 6; 10 tries fail one request in 27 000)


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


class Requests:
    """Commands, parameters, stream intervals and TIMESYNC of one vehicle's session."""

    # the session's, set in its __init__
    link: Link
    telemetry: Telemetry
    params: dict[str, float]
    lag_samples: deque[float]
    _pending: list[Pending]
    _timesync_sent: dict[int, float]

    if TYPE_CHECKING:

        @property
        def sysid(self) -> int: ...

        @property
        def autopilot(self) -> str: ...

    # ------------------------------------------------------------------ answers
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
        # against the stamp itself: ts1's nanoseconds only tell our requests apart
        lag = (m.tc1 - m.ts1 // 1_000_000 * 1_000_000) * 1e-9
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
        return self._request(f"param {name}", msg, SETUP_TRIES)

    def write_param(self, name: str, value: float, integer: bool) -> Pending:
        kind = mav.MAV_PARAM_TYPE_INT32 if integer else mav.MAV_PARAM_TYPE_REAL32
        wire = value
        if integer and self.autopilot == PX4:
            wire = struct.unpack("<f", struct.pack("<i", round(value)))[0]
        msg = mav.MAVLink_param_set_message(self.sysid, 1, name.encode(), wire, kind)
        return self._request(f"param {name}", msg, SETUP_TRIES)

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


_INT_TYPES = {
    mav.MAV_PARAM_TYPE_INT8,
    mav.MAV_PARAM_TYPE_INT16,
    mav.MAV_PARAM_TYPE_INT32,
    mav.MAV_PARAM_TYPE_UINT8,
    mav.MAV_PARAM_TYPE_UINT16,
    mav.MAV_PARAM_TYPE_UINT32,
}
