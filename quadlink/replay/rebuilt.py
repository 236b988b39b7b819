"""What ``rebuild`` makes of a log: its vehicles (``Member``: who each is, its origin in the
world, its clock against the leader's, the ticks the flight loop answered and its track) and
the flight (``RebuiltFlight``: the members, the mission clock and the reference flown), plus
which of a vehicle's reports the flight loop took, judged as its session judged them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from quadlink.config.scenario import Scenario
from quadlink.fly.clock import mission_time_s
from quadlink.fly.record import Track
from quadlink.logs.flightlog import FlightLog, Kinematic, VehicleLog
from quadlink.model.mission import Heading, Join, MissionReference
from quadlink.model.trajectory import Trajectory

from ..mavlink.trust import PositionGate, StampTrack

Array = NDArray[np.float64]


@dataclass
class Member:
    """One vehicle of the flight: who it is, where its origin is, and its clock."""

    index: int  # 0 the leader, then the followers in formation-slot order; or log order
    name: str
    role: str  # leader | follower | vehicle
    sysid: int
    log: VehicleLog
    origin_enu: Array  # (3,) [m]
    clock_offset_ms: float = 0.0  # its clock minus the leader's (quadlink logs)
    hover_throttle: float | None = None
    weight_n: float | None = None
    tick_rows: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    tick_log_t: Array = field(default_factory=lambda: np.zeros(0))  # (k,) log time of each tick's telemetry
    # (k,) each tick's attitude and position report: rows of log.attitude, log.kinematic
    att_rows: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    kin_rows: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    track: Track = field(default_factory=Track)
    join: Join = field(default_factory=Join)  # its path to its place at mission start (quadlink logs)
    _taken: NDArray[np.int64] | None = None

    @property
    def pos_rows(self) -> NDArray[np.int64]:
        """The rows of log.kinematic the flight loop took (``taken_positions``)."""
        if self._taken is None:
            self._taken = taken_positions(self.log.kinematic)
        return self._taken


@dataclass
class RebuiltFlight:
    """A log's flight as ``rebuild`` put it back: its members, and the clock of their tracks."""

    log: FlightLog
    members: list[Member]
    mission_clock: bool  # tracks are on mission time (else the log's clock from its start)
    t0_ms: float | None = None  # quadlink logs: mission start on the fleet clock
    t0_log_s: float = 0.0  # the log time of track time 0 (quadlink logs: of the first tick)
    scenario_offset_s: float = 0.0
    alignment_s: float | None = None  # other logs with a config: the fitted shift of mission time 0
    heading: Heading | None = None  # quadlink logs: the mission's heading (None: the reference's yaw)
    frame_yaw: float | None = None  # quadlink logs: the slots' frame (None: the leader's measured yaw)

    def reference(self, s: Scenario) -> Trajectory:
        """What the leader was asked to fly: the config's reference with the flight's heading
        and the leader's join (``quadlink.model.mission``), as ``quadlink fly`` flew it."""
        lead = next((m for m in self.members if m.role == "leader"), None)
        join = lead.join if lead is not None else Join()
        if self.heading is None and join.duration_s <= 0.0:
            return s.reference
        return MissionReference(s.reference, self.heading, join)

    def to_track_time(self, t_log_s: Array, m: Member | None = None) -> Array:
        """Log times [s] on the tracks' clock. A quadlink log is stamped in wall time, and a
        lockstep flight's mission time runs faster than that: its log times go through the
        vehicle's own telemetry (log time -> its stamp) onto the mission clock."""
        t = np.asarray(t_log_s, dtype=np.float64)
        m = m if m is not None else (self.members[0] if self.members else None)
        if self.t0_ms is None or m is None or m.log.kinematic.t_s.size < 2:
            return t - self.t0_log_s
        kin = m.log.kinematic
        rows = m.pos_rows
        lt = np.maximum.accumulate(kin.t_s[rows])
        stamp = np.interp(t, lt, kin.stamp_ms[rows])
        stamp = np.where(t < lt[0], kin.stamp_ms[rows[0]] + (t - lt[0]) * 1e3, stamp)
        stamp = np.where(t > lt[-1], kin.stamp_ms[rows[-1]] + (t - lt[-1]) * 1e3, stamp)
        return np.asarray(mission_time_s(stamp, m.clock_offset_ms, self.t0_ms))

    def sample_time(self, m: Member, t_log_s: Array, stamp_ms: Array) -> Array:
        """Samples' times on the tracks' clock: from their own stamps where the flight's clock
        is known (a quadlink log), else from the log's clock."""
        if self.t0_ms is not None and stamp_ms.size and np.all(np.isfinite(stamp_ms)):
            return np.asarray(mission_time_s(stamp_ms, m.clock_offset_ms, self.t0_ms))
        return self.to_track_time(t_log_s, m)


def taken_positions(kin: Kinematic) -> NDArray[np.int64]:
    """The position reports the flight loop took, judged in the order they came as the
    session judges them (``mavlink.trust``): a new stamp on the stream's clock, then a
    position a quadrotor can have. Without stamps: every report."""
    n = kin.stamp_ms.size
    if n == 0 or not np.all(np.isfinite(kin.stamp_ms)):
        return np.arange(n, dtype=np.int64)
    track, gate = StampTrack(), PositionGate()
    keep = []
    for i in range(n):
        trial = replace(track)
        verdict, u = trial.accept(int(kin.stamp_ms[i]))
        if verdict == "new":  # a refused position leaves the clock as it was (Session._stamp)
            if gate.judge(u * 1e-3, kin.pos_local_enu[i], kin.vel_enu[i])[0] != "refuse":
                track = trial
                keep.append(i)
            continue
        track = trial
        if verdict in ("old", "held"):
            continue
        if verdict == "reboot":
            gate.forget()
        if gate.judge(u * 1e-3, kin.pos_local_enu[i], kin.vel_enu[i])[0] != "refuse":
            keep.append(i)
    return np.asarray(keep, dtype=np.int64)


def accepted(stamp_ms: Array, strict: bool) -> NDArray[np.int64]:
    """The samples the flight loop took: newer stamps only (positions: strictly newer)."""
    if stamp_ms.size == 0:
        return np.zeros(0, dtype=np.int64)
    before = np.maximum.accumulate(np.concatenate([[-np.inf], stamp_ms[:-1]]))
    keep = stamp_ms > before if strict else stamp_ms >= before
    return np.nonzero(keep)[0]
