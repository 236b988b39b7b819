"""A small pymavlink client for the sitl_mock tests: real sockets, real encoding."""

from __future__ import annotations

import math
import struct
import time
from typing import Any

from pymavlink import mavutil

PX4_OFFBOARD = (6, 0)
PX4_LOITER = (4, 3)


def quat_ned(roll: float, pitch: float, yaw: float) -> list[float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


class Client:
    def __init__(self, url: str, sysid: int = 1, **kw: Any) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=255, source_component=190, **kw)
        self.sysid = sysid
        self.latest: dict[str, Any] = {}

    def close(self) -> None:
        self.conn.close()

    def pump(self, seconds: float = 0.0) -> None:
        """Read everything that has arrived (for ``seconds``), keeping the newest of each type."""
        end = time.monotonic() + seconds
        while True:
            m = self.conn.recv_match(
                blocking=seconds > 0, timeout=max(0.0, min(0.05, end - time.monotonic()))
            )
            if m is not None:
                if m.get_srcSystem() == self.sysid or m.get_type() == "BAD_DATA":
                    self.latest[m.get_type()] = m
                continue
            if time.monotonic() >= end:
                return

    def wait(self, kind: str, cond: Any = None, timeout: float = 10.0) -> Any:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.conn.recv_match(type=kind, blocking=True, timeout=0.1)
            if m is not None and m.get_srcSystem() == self.sysid and (cond is None or cond(m)):
                return m
        raise TimeoutError(f"no {kind} from system {self.sysid} within {timeout} s")

    def command(self, cmd: int, *params: float, timeout: float = 5.0) -> int:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.conn.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
        return int(self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout).result)

    def arm(self, on: bool = True) -> int:
        return self.command(400, 1 if on else 0)

    def px4_mode(self, main: int, sub: int = 0) -> int:
        return self.command(176, 1, main, sub)

    def ap_mode(self, number: int) -> int:
        return self.command(176, 1, number)

    def attitude(self, q: list[float], thrust: float, echo_ms: int = 0) -> None:
        self.conn.mav.set_attitude_target_send(echo_ms, self.sysid, 1, 0b00000111, q, 0, 0, 0, thrust)

    def stream(self, q: list[float], thrust: float, seconds: float, rate_hz: float = 50.0) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.attitude(q, thrust)
            self.pump(1.0 / rate_hz)

    def fly_for(self, q: list[float], thrust: float, sim_s: float, rate_hz: float = 50.0) -> None:
        """Send the setpoint at rate_hz (wall) until the vehicle's own clock (time_boot_ms) has
        run sim_s: a loaded machine slows the simulator, not what it must have done meanwhile."""
        self.pump()
        # counted from the first stamp that arrives now: ``latest`` may hold messages from
        # before a wait() that did not store what it read
        start: int | None = None
        wall_end = time.monotonic() + 60.0 + 4.0 * sim_s  # a hang guard only
        due = 0.0
        while (now := time.monotonic()) < wall_end:
            if now >= due:
                self.attitude(q, thrust)
                due = now + 1.0 / rate_hz
            m = self.conn.recv_match(blocking=True, timeout=max(0.0, min(0.005, due - now)))
            if m is None or m.get_srcSystem() != self.sysid:
                continue
            self.latest[m.get_type()] = m
            t = getattr(m, "time_boot_ms", None)
            if t is None:
                continue
            if start is None:
                start = t
            elif t - start >= sim_s * 1000.0:
                return
        raise TimeoutError(f"the vehicle's clock did not run {sim_s:g} s")

    def param_set(self, name: str, value: float, px4_int: bool = False) -> float:
        """Set a parameter; PX4 integers travel bytewise in the float field (as MAVSDK sends them)."""
        kind = mavutil.mavlink.MAV_PARAM_TYPE_INT32 if px4_int else mavutil.mavlink.MAV_PARAM_TYPE_REAL32
        wire = struct.unpack("<f", struct.pack("<i", int(value)))[0] if px4_int else value
        self.conn.mav.param_set_send(self.sysid, 1, name.encode(), wire, kind)
        m = self.wait("PARAM_VALUE", lambda m: m.param_id == name)
        if px4_int and m.param_type == mavutil.mavlink.MAV_PARAM_TYPE_INT32:
            return float(struct.unpack("<i", struct.pack("<f", m.param_value))[0])
        return float(m.param_value)
