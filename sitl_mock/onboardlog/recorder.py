"""Every vehicle's onboard log, fed one snapshot a tick (``sitl_mock.snapshot``): what is logged
when."""

from __future__ import annotations

from pathlib import Path

from quadlink.errors import QuadlinkError

from .. import frames
from ..snapshot import FleetSnapshot, VehicleSnapshot
from .ardupilot import ArduPilotLog
from .px4 import Px4Log
from .records import Sample, Status

LOG_HZ = 50.0  # state records per second
STATUS_PERIOD_S = 1.0  # PX4's vehicle_status is also logged this often without a change


class OnboardLogs:
    """Every vehicle's onboard log, fed once per tick (``tick``), from ``first``: the fleet at
    boot. A snapshot must carry the reported state on the ticks ``samples`` names."""

    def __init__(self, directory: str | Path, tick_hz: float, first: FleetSnapshot) -> None:
        folder = Path(directory)
        self.every = max(1, round(tick_hz / LOG_HZ))  # ticks between state records
        self.logs: list[Px4Log | ArduPilotLog] = []
        self._params: list[dict[str, float]] = []
        self._status: list[tuple[bool, str, bool] | None] = [None] * len(first.vehicles)
        self._status_due = 0.0
        t_us = _us(first.t)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            for vehicle in first.vehicles:
                sysid = vehicle.sysid
                params = {k: round(v) if k in vehicle.int_params else v for k, v in vehicle.params.items()}
                home = vehicle.home
                home_deg = (home[0] * 1e-7, home[1] * 1e-7, home[2])
                if vehicle.personality == "px4":
                    self.logs.append(Px4Log(folder / f"vehicle{sysid}.ulg", t_us, sysid, params, home_deg))
                else:
                    self.logs.append(ArduPilotLog(folder / f"vehicle{sysid}.bin", t_us, params, home_deg))
                self._params.append(dict(vehicle.params))
        except OSError as exc:
            self.close()
            raise QuadlinkError(
                f"--onboard-log {folder}: cannot write there ({exc.strerror or exc})"
            ) from None
        self._record_status(first)
        self.flush()

    def samples(self, ticks: int) -> bool:
        """Whether the state is logged at this tick (its snapshot must carry it)."""
        return ticks % self.every == 0

    def tick(self, now: FleetSnapshot) -> None:
        """Log what happened in the tick just stepped: texts, mode and arming changes, and on
        every ``every``-th tick the state and any changed parameters."""
        t_us = _us(now.t)
        for i, vehicle in enumerate(now.vehicles):
            for severity, text in vehicle.texts:  # sent (and cleared) by the telemetry after this
                self.logs[i].text(t_us, severity, text)
        self._record_status(now)
        if self.samples(now.ticks):
            for i, vehicle in enumerate(now.vehicles):
                self.logs[i].sample(_sample(vehicle, t_us))
                if vehicle.params != self._params[i]:
                    for name, value in vehicle.params.items():
                        if self._params[i].get(name) != value:
                            is_int = name in vehicle.int_params
                            self.logs[i].param(t_us, name, round(value) if is_int else value)
                    self._params[i] = dict(vehicle.params)
        self.flush()

    def _record_status(self, now: FleetSnapshot) -> None:
        t_us = _us(now.t)
        periodic = now.t + 1e-9 >= self._status_due
        if periodic:
            self._status_due = now.t + STATUS_PERIOD_S
        for i, v in enumerate(now.vehicles):
            key = (v.armed, v.mode, bool(v.failsafe))  # compared every tick: kept cheap
            if key != self._status[i] or (periodic and isinstance(self.logs[i], Px4Log)):
                self.logs[i].status(Status(t_us, v.armed, v.mode, v.custom_mode, bool(v.failsafe)))
                self._status[i] = key

    def flush(self) -> None:
        for log in self.logs:
            log.flush()

    def close(self) -> None:
        for log in self.logs:
            log.close()


def _us(t_s: float) -> int:
    return round(t_s * 1e6)


def _sample(vehicle: VehicleSnapshot, t_us: int) -> Sample:
    """The vehicle as its telemetry reports it this tick (noise and all)."""
    reported = vehicle.reported
    if reported is None:
        raise ValueError(f"vehicle {vehicle.sysid}: a snapshot without the state on a sampled tick")
    k = reported.kinematics
    sp_euler = frames.euler_enu_flu_to_ned_frd(*(float(c) for c in reported.sp_eta))
    thrust = reported.throttle
    lat, lon, alt = reported.geodetic
    return Sample(
        t_us=t_us,
        pos_ned=k.pos_ned,
        vel_ned=k.vel_ned,
        euler_ned=k.euler,
        quat=k.quat,
        rates_frd=k.rates_frd,
        sp_euler_ned=sp_euler,
        sp_quat=frames.quat_of_euler(*sp_euler),
        sp_thrust=min(1.0, thrust),
        lat_deg=lat * 1e-7,
        lon_deg=lon * 1e-7,
        alt_m=alt,
    )
