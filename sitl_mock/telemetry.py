"""What the vehicles send: each telemetry stream encoded on its schedule, the status texts,
the impostors the faults add (a second talker, a forged heartbeat, faked position reports),
and the per-tick kinematics as the estimator reports them (``_kinematics``, the one place the
reported state is made: telemetry, requested messages and the fleet's snapshots all read it).

``FleetTelemetry`` is a part of ``fleet.Fleet``: the names annotated below are the fleet's
state it reads.
"""

from __future__ import annotations

import math
import struct
from functools import cached_property
from types import MappingProxyType

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from . import frames
from .attitude import PATH_COMPANION, AutopilotPath
from .autopilot import Autopilot
from .config import FleetConfig
from .faults import CLOCK_JUMP_MS
from .geodesy import wire_position
from .motors import throttle_for
from .readiness import Readiness
from .snapshot import FleetSnapshot, Kinematics, Reported, VehicleSnapshot
from .vehicle import FleetState
from .vehiclelink import VehicleLink

TWIN_CLOCK_LAG_S = 0.25  # dup_sysid: the second talker booted this much after the vehicle
TWIN_SEQ_GAP = 128  # ... and its sequence counter its own, half the range from the vehicle's
# What the vehicle says of itself (no kinematics in them), the rest are its state
_STATUS_MESSAGES = ("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "EKF_STATUS_REPORT")


class FleetTelemetry:
    """Messages out: encoded into each vehicle's up pipe (``_send``), released to its links
    when the faults let them through (``_flush``)."""

    cfg: FleetConfig
    t: float
    ticks: int
    lockstep_every: int
    links: list[VehicleLink]
    autopilots: list[Autopilot]
    state: FleetState
    spawn: np.ndarray
    weight: np.ndarray
    path: AutopilotPath
    readiness: Readiness
    _gate_s: dict[str, float]
    _kin_cache: dict[int, tuple[int, Kinematics]]
    _x_reported: np.ndarray
    _noise: np.ndarray | None

    def _send(self, v: VehicleLink, data: bytes) -> None:
        v.up.push(self.t, data)

    def _flush(self, v: VehicleLink) -> None:
        for data in v.up.pop_due(self.t):
            for link in v.links:
                link.send(data)
            stamp = v.lockstep_packets.pop(data, None)
            if stamp is not None:
                v.released_stamp_ms = max(v.released_stamp_ms, stamp)
        if len(v.lockstep_packets) > 1000:  # the ones the faults dropped or mangled
            v.lockstep_packets.clear()

    def _send_telemetry(self) -> None:
        lockstep_boundary = self.cfg.lockstep and self.ticks % self.lockstep_every == 0
        for v in self.links:
            ap = self.autopilots[v.sysid - 1]
            if v.booting(self.t):
                ap.statustext.clear()
                continue
            if v.up.faults.tampers:
                self._impostors(v, lockstep_boundary)
            for sev, text in ap.statustext:
                self._statustext(v, sev, text)
            ap.statustext.clear()
            if not lockstep_boundary and self.t + 1e-9 < min(v.next_due.values()):
                self._flush(v)  # no stream due (a lockstep stream is due at a boundary only)
                continue
            for name, hz in v.intervals.items():
                lockstep_stream = self.cfg.lockstep and name in ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION")
                if lockstep_stream:
                    due = lockstep_boundary
                else:
                    due = hz > 0.0 and self.t + 1e-9 >= v.next_due[name]
                if due and self.t < self._gate_s[name] - 1e-9:  # not before the vehicle has it
                    v.next_due[name] = self.t  # the stream starts the tick it may
                    continue
                if due:
                    honest = True
                    try:
                        if name == "LOCAL_POSITION_NED" and v.up.faults.tampers:
                            data, honest = self._position_report(v)
                        else:
                            data = self._telemetry(v, name)
                    except (struct.error, OverflowError, ValueError):
                        v.encode_errors += 1  # a value no field can hold: that message is lost
                        continue
                    if lockstep_stream and name == "LOCAL_POSITION_NED" and honest:
                        # (a faked report is not waited for: the client is right to refuse it)
                        v.lockstep_packets[data] = v.clock_ms(self.t)
                    self._send(v, data)
                    if hz > 0.0:
                        v.next_due[name] = max(v.next_due[name] + 1.0 / hz, self.t)
            self._flush(v)

    def _position_report(self, v: VehicleLink) -> tuple[bytes, bool]:
        """LOCAL_POSITION_NED as the faults make it say (nan, inf, spike, clock_jump), and
        whether it is the truth."""
        ts = v.scenario_s(self.t)
        k = self._kinematics(v.sysid - 1)
        pos, vel = list(k.pos_ned), list(k.vel_ned)
        ms = v.clock_ms(self.t)
        honest = True
        for kind, value in (("nan", math.nan), ("inf", math.inf)):
            if v.tamper.due(kind, ts):
                pos, vel, honest = [value] * 3, [value] * 3, False
        if v.tamper.within("spike", ts):
            pos[0] += v.up.faults.spike_m
            honest = False
        if v.tamper.due("clock_jump", ts):
            ms += CLOCK_JUMP_MS
            honest = False
        return v.encode(v.mav.local_position_ned_send, ms, *pos, *vel), honest

    def _impostors(self, v: VehicleLink, lockstep_boundary: bool) -> None:
        """Who else talks as this vehicle: a second talker (dup_sysid), a forged heartbeat."""
        ts = v.scenario_s(self.t)
        i = v.sysid - 1
        ap = self.autopilots[i]
        if v.tamper.due("spoof_heartbeat", ts):
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if ap.armed else 0)
            hold = ap.personality.modes[ap.personality.hold]
            status = mav.MAV_STATE_ACTIVE if ap.armed else mav.MAV_STATE_STANDBY
            self._send(
                v,
                v.encode(
                    v.forger.heartbeat_send,
                    mav.MAV_TYPE_QUADROTOR,
                    ap.personality.autopilot,
                    base,
                    hold,
                    status,
                    3,
                ),
            )
        if not v.tamper.within("dup_sysid", ts):
            return
        if v.twin is None:
            v.twin = mav.MAVLink(v.sink, srcSystem=v.sysid, srcComponent=1)
            v.twin.seq = (v.mav.seq + TWIN_SEQ_GAP) % 256
            v.twin_next_hb = self.t
        twin = v.twin
        ms = max(0, v.clock_ms(self.t) - round(TWIN_CLOCK_LAG_S * 1000.0))
        if self.t + 1e-9 >= v.twin_next_hb:  # disarmed, standing by, in its boot mode
            v.twin_next_hb = self.t + 1.0
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            boot = ap.personality.modes[ap.personality.hold]  # a vehicle standing by
            self._send(
                v,
                v.encode(
                    twin.heartbeat_send,
                    mav.MAV_TYPE_QUADROTOR,
                    ap.personality.autopilot,
                    base,
                    boot,
                    mav.MAV_STATE_STANDBY,
                    3,
                ),
            )
        if self.ticks % max(1, round(self.cfg.tick_hz / 50.0)) == 0:  # its own 50 Hz telemetry
            self._send(v, v.encode(twin.local_position_ned_send, ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            self._send(
                v, v.encode(twin.attitude_quaternion_send, ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 4)
            )

    def _kinematics(self, i: int) -> Kinematics:
        """What the vehicle's estimator would report, in MAVLink's frames, once per tick."""
        cached = self._kin_cache.get(i)
        if cached is not None and cached[0] == self.ticks:
            return cached[1]
        x = self._x_reported[i]
        px, py, pz = (float(c) for c in x[0:3] - self.spawn[i])
        noise = self._noise[i] if self._noise is not None else np.zeros(5)
        if self.cfg.noise_pos_m:
            px, py, pz = (c + float(noise[k]) * self.cfg.noise_pos_m for k, c in enumerate((px, py, pz)))
        roll, pitch, yaw = frames.euler_enu_flu_to_ned_frd(float(x[6]), float(x[7]), float(x[8]))
        if not (abs(roll) <= math.pi and abs(pitch) <= math.pi / 2):  # after a flip: canonical angles
            roll, pitch, yaw = frames.euler_of(frames.rot_zyx(roll, pitch, yaw))
        if self.cfg.noise_att_rad:
            sd = self.cfg.noise_att_rad
            roll, pitch = roll + float(noise[3]) * sd, pitch + float(noise[4]) * sd
        p, q, r = frames.body_rates_flu(float(x[6]), float(x[7]), x[9:12])
        kin = Kinematics(
            pos_ned=(py, px, -pz),
            vel_ned=(float(x[4]), float(x[3]), -float(x[5])),
            euler=(roll, pitch, yaw),
            rates_frd=(float(p), -float(q), -float(r)),
            quat=frames.quat_of_euler(roll, pitch, yaw),
            pos_enu=(
                px + float(self.spawn[i, 0]),
                py + float(self.spawn[i, 1]),
                pz + float(self.spawn[i, 2]),
            ),
        )
        self._kin_cache[i] = (self.ticks, kin)
        return kin

    def _telemetry(self, v: VehicleLink, name: str) -> bytes:
        """One message of a stream, encoded as the vehicle sends it now."""
        k = self._kinematics(v.sysid - 1)
        if name in _STATUS_MESSAGES:
            return self._status_message(v, name)
        return self._state_message(v, name, k)

    def _status_message(self, v: VehicleLink, name: str) -> bytes:
        i = v.sysid - 1
        s = self.state
        ap = self.autopilots[i]
        m = v.mav
        if name == "HEARTBEAT":
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if ap.armed else 0)
            status = mav.MAV_STATE_ACTIVE if ap.armed else mav.MAV_STATE_STANDBY
            if s.crashed[i]:
                status = mav.MAV_STATE_EMERGENCY
            return v.encode(
                m.heartbeat_send,
                mav.MAV_TYPE_QUADROTOR,
                ap.personality.autopilot,
                base,
                ap.custom_mode,
                status,
                3,
            )
        if name == "SYS_STATUS":
            sensors = 0b1111111 | mav.MAV_SYS_STATUS_PREARM_CHECK
            remaining = max(0, 100 - int(self.t / 36.0))
            return v.encode(
                m.sys_status_send,
                sensors,
                sensors,
                self.readiness.health_bits(self.t),  # the pre-arm checks pass once it is ready
                200,
                16000 - 10 * (100 - remaining),
                -1,
                remaining,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        if name == "EXTENDED_SYS_STATE":
            landed_state = mav.MAV_LANDED_STATE_ON_GROUND if s.landed[i] else mav.MAV_LANDED_STATE_IN_AIR
            return v.encode(m.extended_sys_state_send, 0, landed_state)
        if name == "EKF_STATUS_REPORT":
            good = self.readiness.ready(self.t)
            var = 0.02 if good else 0.0  # what a settled EKF3 reports in SITL
            flags = self.readiness.ekf_flags(self.t)
            return v.encode(m.ekf_status_report_send, flags, var, var, var, var if good else 0.0, 0.0, 0.0)
        raise KeyError(name)

    def _state_message(self, v: VehicleLink, name: str, k: Kinematics) -> bytes:
        i = v.sysid - 1
        s = self.state
        ms = v.clock_ms(self.t)
        roll, pitch, yaw = k.euler
        rates = k.rates_frd
        pos_ned, vel_ned = k.pos_ned, k.vel_ned
        m = v.mav
        if name == "ATTITUDE":
            return v.pack(name, ms, roll, pitch, yaw, *rates)
        if name == "ATTITUDE_QUATERNION":
            return v.pack(name, ms, *k.quat, *rates, [0.0, 0.0, 0.0, 0.0])
        if name == "LOCAL_POSITION_NED":
            return v.pack(name, ms, *pos_ned, *vel_ned)
        if name == "GLOBAL_POSITION_INT":
            lat, lon, alt = self.geodetic(np.array(k.pos_enu))
            rel = -pos_ned[2] * 1000.0
            hdg = round(math.degrees(yaw) % 360.0 * 100.0) % 36000
            return v.pack(
                name,
                ms,
                lat,
                lon,
                _clamp(alt * 1000.0, 31),
                _clamp(rel, 31),
                *(_clamp(c * 100.0, 15) for c in vel_ned),
                hdg,
            )
        if name == "ATTITUDE_TARGET":
            r, p_, y = frames.euler_enu_flu_to_ned_frd(*(float(c) for c in s.sp_eta[i]))
            q = frames.quat_of_euler(r, p_, y)
            thrust = self.throttle_setpoint(i)
            return v.pack(name, ms, 0b00000111, q, 0.0, 0.0, 0.0, min(1.0, thrust))
        if name == "HOME_POSITION":
            lat, lon, alt = self.geodetic(self.spawn[i])
            return v.encode(
                m.home_position_send,
                lat,
                lon,
                int(alt * 1000.0),
                0.0,
                0.0,
                0.0,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
                int(self.t * 1e6),
            )
        raise KeyError(name)

    def _statustext(self, v: VehicleLink, severity: int, text: str) -> None:
        """STATUSTEXT, a text longer than 50 bytes in chunks as MAVLink 2 sends it (an id
        shared by the chunks, chunk_seq counting up)."""
        data = text.encode()
        if len(data) <= 50:
            self._send(v, v.encode(v.mav.statustext_send, severity, data))
            return
        v.text_id = v.text_id % 65535 + 1
        for k in range(0, len(data), 50):
            chunk = data[k : k + 50]
            self._send(v, v.encode(v.mav.statustext_send, severity, chunk, v.text_id, k // 50))

    def throttle_setpoint(self, i: int) -> float:
        """The normalized thrust vehicle i is asked for (ATTITUDE_TARGET, the onboard log): the
        setpoint's own in ATTITUDE mode, the position or climb-rate loop's otherwise."""
        ratio = float(self.state.sp_thrust[i]) / float(self.weight[i])
        if self.path.p.kind == PATH_COMPANION:
            return ratio * self.autopilots[i].personality.true_hover
        return float(throttle_for(ratio, self.path.p.motors))

    def geodetic(self, pos_enu: np.ndarray) -> tuple[int, int, float]:
        """(lat 1e7 deg, lon 1e7 deg, alt m) of a world-ENU point, on WGS-84 (sitl_mock.geodesy)."""
        return wire_position(pos_enu, (self.cfg.home_lat_deg, self.cfg.home_lon_deg, self.cfg.home_alt_m))

    @cached_property
    def homes(self) -> tuple[tuple[int, int, float], ...]:
        """Each vehicle's home, its local origin (where it spawned), on the globe."""
        return tuple(self.geodetic(self.spawn[i]) for i in range(len(self.spawn)))

    # ------------------------------------------------------------------ snapshots
    def snapshot(self, state: bool) -> FleetSnapshot:
        """This tick as the vehicles report it, frozen (``sitl_mock.snapshot``); ``state``:
        with each vehicle's reported state (``Reported``)."""
        return FleetSnapshot(
            self.t, self.ticks, tuple(self._vehicle_snapshot(i, state) for i in range(len(self.autopilots)))
        )

    def _vehicle_snapshot(self, i: int, state: bool) -> VehicleSnapshot:
        ap = self.autopilots[i]
        reported = None
        if state:
            k = self._kinematics(i)
            reported = Reported(
                kinematics=k,
                sp_eta=tuple(float(c) for c in self.state.sp_eta[i]),  # type: ignore[arg-type]
                throttle=self.throttle_setpoint(i),
                geodetic=self.geodetic(np.array(k.pos_enu)),
            )
        return VehicleSnapshot(
            sysid=i + 1,
            personality=ap.personality.name,
            int_params=ap.personality.int_params,
            params=MappingProxyType(dict(ap.params)),
            armed=ap.armed,
            mode=ap.mode,
            custom_mode=ap.custom_mode,
            failsafe=ap.failsafe,
            texts=tuple(ap.statustext),
            home=self.homes[i],
            reported=reported,
        )


def _clamp(value: float, bits: int) -> int:
    """A rounded value that fits a signed field of ``bits`` + 1 bits."""
    limit = (1 << bits) - 1
    return int(max(-limit, min(limit, round(value)))) if math.isfinite(value) else 0
