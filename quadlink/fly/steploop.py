"""The loop of ``quadlink characterize`` (``characterization``'s base): one link pumped
without blocking, the 50 Hz setpoint stream clocked by the vehicle's ATTITUDE, and the watch
that stops the test (telemetry gone, attitude past the step, sinking, a pilot's mode). Times
are the vehicle's ``time_boot_ms``; the decisions are ``steptest``'s."""

from __future__ import annotations

import math
import select
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from quadlink.logs.tlog_writer import TlogWriter
from quadlink.mavlink.link import SOURCE_COMPONENT, SOURCE_SYSTEM, Link

from ..errors import FlightError
from ..mavlink import codec
from ..mavlink.session import PX4, Pending, Session
from .steptest import HeightHold, Options, Samples, Segment, StepRecord, safety_problem, setpoint_of

Log = Callable[[str], None]

SETPOINT_EVERY_MS = 18  # a setpoint on the first ATTITUDE 18 ms (vehicle) after the last: 50 Hz
TELEMETRY_TIMEOUT_S = 0.5  # the watch: no ATTITUDE for this long
ANSWER_TIMEOUT_S = 10.0  # wall seconds for a stream, a parameter, a mode switch to answer

# phases
CONNECTING, STREAMING, STEPPING, ENDING = "connecting", "streaming", "stepping", "ending"


class SafetyStopError(Exception):
    """The watch stopped the test; the message says why."""


class StepLoop:
    """One vehicle's link during a step test: pumped, streamed to and watched; the phases
    (``characterization.Characterization``) run on it."""

    def __init__(self, opts: Options, log: Log, tlog: TlogWriter | None = None) -> None:
        self.opts = opts
        self.log = log
        self.tlog = tlog
        if tlog is not None:
            tlog.hold()  # one write(2) per pass of the loop
        self._log_encoder = codec.LogEncoder(SOURCE_SYSTEM, SOURCE_COMPONENT)
        self.link = Link(opts.url, tlog, connect_timeout_s=opts.connect_timeout_s)
        self.session = Session("vehicle", self.link, opts.autopilot, opts.sysid)
        self.stop_requested = False  # set by the first Ctrl-C / SIGTERM
        self.phase = CONNECTING
        self.samples = Samples()
        self.steps: list[StepRecord] = []
        self.took_off = False
        self.hover = 0.5
        # the newest ATTITUDE: its stamp and when it arrived (wall clock)
        self.newest_ms = -1
        self.newest_wall = 0.0
        self._gap_ms = 0  # the largest stamp gap seen while the watch runs
        self._stamps: deque[int] = deque(maxlen=64)  # the newest ATTITUDE stamps, for its rate
        self._new_attitude = False
        # the setpoint stream
        self.streaming = False
        self.levelling = False  # a stop: keep sending level even without telemetry
        self.stream_first_ms = -1
        self.last_sent_ms = -1
        self._last_sent_wall = 0.0
        self.yaw_hold = 0.0
        self.height: HeightHold | None = None
        self.z_start_m = 0.0
        self.plan: list[Segment] = []
        self.t0_s: float | None = None  # the test's start, vehicle time
        self._segment: Segment | None = None
        self._offboard_seen = False
        self.problem = ""  # set by the watch

    # ------------------------------------------------------------------ who and where
    @property
    def where(self) -> str:
        s = self.session
        if s.heartbeat is None:
            return self.opts.url
        return f"{s.autopilot} system {s.sysid} ({self.opts.url})"

    def note(self, text: str) -> None:
        """A progress line, and the same as STATUSTEXT in the tlog."""
        self.log(f"quadlink characterize: {text}")
        if self.tlog is not None:
            self.tlog.write(self._log_encoder.statustext(f"ql {text}"[:50]))

    # ------------------------------------------------------------------ the loop
    def pump(self, timeout_s: float) -> None:
        """Wait up to timeout_s for traffic, take it, then stream and watch."""
        if self.tlog is not None:
            self.tlog.flush()
        try:
            readable = select.select([self.link.fileno()], [], [], max(0.0, timeout_s))[0]
        except (OSError, ValueError):
            readable = [True]  # not selectable (some serial ports): just read
        wall = time.monotonic()
        if readable:
            for m in self.link.recv():
                self.session.handle(m, wall)
                if m.get_type() == "ATTITUDE" and self._from_vehicle(m):
                    self._attitude(m, wall)
        self.session.poll(wall)
        self._stream(wall)
        self._watch(time.monotonic())

    def wait_for(self, what: str, done: Callable[[], bool], timeout_s: float) -> None:
        """Pump until done(); FlightError(what) after timeout_s of wall time."""
        deadline = time.monotonic() + timeout_s
        while not done():
            if self.stop_requested:
                raise KeyboardInterrupt
            if self.problem and self.phase in (STREAMING, STEPPING):
                raise SafetyStopError(self.problem)
            if time.monotonic() > deadline:
                raise FlightError(f"{self.where}: {what}")
            self.pump(0.005)

    def _resolve(self, what: str, pending: Pending) -> Pending:
        self.wait_for(f"{what}: no answer", lambda: pending.done, ANSWER_TIMEOUT_S)
        return pending

    def _from_vehicle(self, m: Any) -> bool:
        hb = self.session.heartbeat
        return hb is not None and m.get_srcSystem() == hb.sysid and m.get_srcComponent() == hb.compid

    def _attitude(self, m: Any, wall: float) -> None:
        a = codec.attitude_of(m)
        if a is None or a.stamp_ms <= self.newest_ms:
            return  # nonsense, a duplicate, or late
        if self.newest_ms >= 0 and self.phase in (STREAMING, STEPPING):
            self._gap_ms = max(self._gap_ms, a.stamp_ms - self.newest_ms)
        self.newest_ms, self.newest_wall = a.stamp_ms, wall
        self._stamps.append(a.stamp_ms)
        self._new_attitude = True
        if self.phase in (STREAMING, STEPPING):
            self.samples.t_s.append(a.stamp_ms * 1e-3)
            self.samples.roll.append(float(a.euler_enu_flu[0]))
            self.samples.pitch.append(float(a.euler_enu_flu[1]))

    def vehicle_now_s(self) -> float:
        """The vehicle's time now [s]: the newest ATTITUDE's stamp plus the wall time since it
        arrived. At real time that is exact. On a simulator running K times faster the stamp
        carries the time and the remainder (the fraction of a millisecond between taking the
        telemetry and sending the setpoint) counts 1/K of what it should: a step is then timed
        at most that early, never later than it left. (Scaling the remainder by a measured pace
        would be exact only while the simulator keeps pace: one that stalls for a moment on a
        busy machine would have a step timed after it was applied.)"""
        return self.newest_ms * 1e-3 + (time.monotonic() - self.newest_wall)

    # ------------------------------------------------------------------ the setpoint stream
    def _stream(self, wall: float) -> None:
        """One setpoint on the first ATTITUDE at least 18 ms (vehicle) after the last one: the
        50 Hz stream is clocked by telemetry, so it never runs on blind. Only after a stop does
        it go on by the wall clock (level is the safe thing to hold)."""
        if not self.streaming:
            self._new_attitude = False
            return
        fresh = self._new_attitude and self.newest_ms - self.last_sent_ms >= SETPOINT_EVERY_MS
        blind = self.levelling and wall - self._last_sent_wall >= SETPOINT_EVERY_MS * 1e-3
        self._new_attitude = False
        if not (fresh or blind):
            return
        now_s = self.vehicle_now_s()
        segment = self._segment_at(now_s)
        if segment is not self._segment:
            self._segment = segment
            if segment is not None and segment.axis is not None:
                # The step's time is taken as this setpoint leaves (newest stamp + the time
                # since it arrived): the dead time counts from the command, as the reference does.
                self.steps.append(StepRecord(segment, now_s))
                self.note(segment.label)
        roll, pitch = setpoint_of(segment)
        dt = (self.newest_ms - self.last_sent_ms) * 1e-3 if self.last_sent_ms >= 0 else 0.0
        thrust = self._thrust(min(max(dt, 0.0), 0.1), math.cos(roll) * math.cos(pitch))
        target = np.array([roll, pitch, self.yaw_hold])
        self.link.send(codec.attitude_target(self.session.sysid, self.newest_ms, target, thrust))
        if self.stream_first_ms < 0:
            self.stream_first_ms = self.newest_ms
        self.last_sent_ms, self._last_sent_wall = self.newest_ms, wall

    def _segment_at(self, now_s: float) -> Segment | None:
        if self.t0_s is None or self.levelling:
            return None
        t = now_s - self.t0_s
        for seg in self.plan:
            if seg.start_s <= t < seg.end_s:
                return seg
        return None

    def _thrust(self, dt_s: float, cos_tilt: float) -> float:
        p = self.session.telemetry.position
        if self.height is None:
            return self.hover / max(cos_tilt, 0.5)
        z = float(p.pos_local_enu[2]) if p is not None else None
        vz = float(p.vel_enu[2]) if p is not None else None
        return self.height.thrust(dt_s, z, vz, cos_tilt)

    def _start_stream(self) -> None:
        a = self.session.telemetry.attitude
        p = self.session.telemetry.position
        assert a is not None and p is not None
        self.yaw_hold = float(a.euler_enu_flu[2])
        self.height = HeightHold(self.hover, float(p.pos_local_enu[2]))
        self.stream_first_ms = self.last_sent_ms = -1
        self.streaming = True

    # ------------------------------------------------------------------ the watch
    def _watch(self, wall: float) -> None:
        if self.phase not in (STREAMING, STEPPING) or self.problem:
            return
        if self.newest_ms >= 0 and wall - self.newest_wall > TELEMETRY_TIMEOUT_S:
            self.problem = f"no ATTITUDE for {wall - self.newest_wall:.1f} s (wall clock)"
        elif self._gap_ms > TELEMETRY_TIMEOUT_S * 1000.0:
            self.problem = f"a {self._gap_ms / 1000.0:.1f} s hole in the ATTITUDE stream (vehicle time)"
        if self.problem or self.phase != STEPPING:
            return
        a, p = self.session.telemetry.attitude, self.session.telemetry.position
        if a is not None:
            z = float(p.pos_local_enu[2]) if p is not None else None
            self.problem = safety_problem(a.euler_enu_flu, self.opts.angle_rad, z, self.z_start_m)
        s = self.session
        if s.in_offboard:
            self._offboard_seen = True
        elif self._offboard_seen and not self.problem:
            raise FlightError(
                f"{self.where}: left {'OFFBOARD' if s.autopilot == PX4 else 'GUIDED'} "
                f"(now {s.mode_name}): test stopped, the vehicle is not fought"
            )
