"""``quadlink characterize``: a vehicle's attitude response, measured by steps (DESIGN.md s6).

Real autopilots' attitude loops are several times slower than the paper assumes, so the outer
loops' gains must come from each vehicle's measured response. From a hover, the command steps
roll and then pitch by SET_ATTITUDE_TARGET at 50 Hz, 0 -> +A -> 0 -> -A -> 0 (every other
cycle -A first, so that the vehicle's drift cancels), each level held ``--hold-s``, while it
records ATTITUDE at 100 Hz in the vehicle's own time; then it measures every step
(``quadlink.control.response``), fits a first-order-plus-dead-time model per axis, prints the
table and writes the model as a flight-config snippet.

Safety: it refuses on the ground unless told to take off; the angle is at most 20 degrees and
the run's length is fixed before it starts; a watch stops the steps, levels the vehicle and
holds it (or lands it, if it took off itself) when the attitude goes more than 10 degrees past
the step, the vehicle sinks 1.5 m below where the test began, or telemetry stops for 0.5 s.
A vehicle taken out of OFFBOARD/GUIDED (a pilot, a failsafe) is left alone. Ctrl-C lands.

Time: setpoints are clocked by the vehicle's ATTITUDE stream and every time is the vehicle's
``time_boot_ms``, so the test runs the same at real time and on a faster simulator.

The decisions (plan, height hold, the watch's verdict, the analysis) are pure functions in
``quadlink.fly.steptest``; this module is the loop that does the IO and calls them.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import select
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from quadlink.logs.tlog_writer import TlogWriter
from quadlink.mavlink.link import SOURCE_COMPONENT, SOURCE_SYSTEM, Link
from quadlink.model import frames

from ..errors import FlightError, QuadlinkError
from ..mavlink import codec, mav
from ..mavlink.session import ARDUPILOT, PX4, Pending, Session
from .preflight import GUID_OPTIONS_THRUST, not_ready
from .steptest import (
    CONNECT_TIMEOUT_S,
    AxisResult,
    HeightHold,
    Options,
    Samples,
    Segment,
    StepRecord,
    analyse,
    drift_m,
    model_lines,
    model_of,
    plan,
    safety_problem,
    setpoint_of,
    table_lines,
    yaml_snippet,
)

Log = Callable[[str], None]

ATTITUDE_HZ = 100.0  # the reference test's sampling
POSITION_HZ = 50.0  # LOCAL_POSITION_NED: the height hold and the sink watch
EXT_STATE_HZ = 2.0  # EXTENDED_SYS_STATE: on the ground or in the air
SETPOINT_EVERY_MS = 18  # a setpoint on the first ATTITUDE 18 ms (vehicle) after the last: 50 Hz
RATE_CHECK_S = 0.5  # vehicle seconds of ATTITUDE the rate check looks at
STREAM_BEFORE_OFFBOARD_S = 1.2  # PX4 takes OFFBOARD only from a stream older than 1 s
OFFBOARD_TRIES = 3
TELEMETRY_TIMEOUT_S = 0.5  # the watch: no ATTITUDE for this long
READY_TIMEOUT_S = 90.0  # ArduPilot SITL needs 35-40 s for its EKF origin
ANSWER_TIMEOUT_S = 10.0  # wall seconds for a stream, a parameter, a mode switch to answer
DISARM_TIMEOUT_S = 120.0

# phases
CONNECTING, STREAMING, STEPPING, ENDING = "connecting", "streaming", "stepping", "ending"


# ---------------------------------------------------------------------- the run
class SafetyStopError(Exception):
    """The watch stopped the test; the message says why."""


@dataclass
class Outcome:
    results: list[AxisResult]
    completed: bool  # every step flown
    interrupted: bool
    vehicle: str


class Characterization:
    """One vehicle's step test over one link. ``run()`` does it all; see the module's docstring."""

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

    # ------------------------------------------------------------------ the phases
    def run(self) -> Outcome:
        completed = interrupted = False
        try:
            try:
                self._connect()
                self._setup_streams()
                self._check_airborne()
                self._read_parameters()
                self._announce()
                if self.opts.takeoff_alt_m is not None and not self._in_air():
                    self._takeoff(self.opts.takeoff_alt_m)
                self._engage()
                self._fly_steps()
                completed = True
                self._end(land=self.took_off)
            except SafetyStopError as stop:
                self.note(f"safety stop: {stop}")
                self._level_then_end()
                action = "landed" if self.took_off else f"holding in {self._hold_name()}"
                raise FlightError(f"{self.where}: safety stop: {stop}: levelled, {action}") from None
        except KeyboardInterrupt:
            # The first Ctrl-C, wherever it came: land a vehicle we have taken (a second one
            # comes out of the signal handler and leaves at once, see run_from_args).
            interrupted = True
            self.stop_requested = False
            if self.session.armed and (self.took_off or self.phase != CONNECTING):
                self.note("interrupted: landing")
                self._end(land=True)
        finally:
            self.streaming = False
            self.link.close()
        t_end = self.samples.t_s[-1] if self.samples.t_s else 0.0
        return Outcome(analyse(self.samples, self.steps, t_end), completed, interrupted, self.where)

    def _connect(self) -> None:
        self.log(f"quadlink characterize: {self.opts.url}: waiting for the autopilot's HEARTBEAT")
        try:
            self.wait_for("", lambda: self.session.heartbeat is not None, self.opts.connect_timeout_s)
        except FlightError:
            raise FlightError(
                f"{self.opts.url}: no HEARTBEAT from an autopilot within {self.opts.connect_timeout_s:g} s"
            ) from None
        s = self.session
        if s.autopilot not in (PX4, ARDUPILOT):
            raise FlightError(f"{self.where}: {s.autopilot} is neither PX4 nor ArduPilot")
        if self.opts.autopilot != "auto" and self.opts.autopilot != s.autopilot:
            raise FlightError(
                f"{self.where}: --autopilot says {self.opts.autopilot}, the vehicle is {s.autopilot}"
            )
        self.note(f"{s.autopilot} system {s.sysid}, mode {s.mode_name}, {'armed' if s.armed else 'disarmed'}")

    def _setup_streams(self) -> None:
        """ATTITUDE at 100 Hz (required), LOCAL_POSITION_NED (required: the height hold and the
        sink watch), EXTENDED_SYS_STATE; then the rate ATTITUDE really arrives at."""
        for msg_id, hz, required in (
            (mav.MAVLINK_MSG_ID_ATTITUDE, ATTITUDE_HZ, True),
            (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, POSITION_HZ, True),
            (mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, EXT_STATE_HZ, False),
        ):
            name = mav.mavlink_map[msg_id].msgname
            p = self._resolve(f"{name} at {hz:g} Hz", self.session.set_message_interval(msg_id, hz))
            if not p.ok and required:
                raise FlightError(f"{self.where}: {name} at {hz:g} Hz refused: {p.error}")
            if not p.ok:
                self.log(f"quadlink characterize: warning: {name} at {hz:g} Hz: {p.error}")
        self._stamps.clear()  # from here on, at the rate asked

        def enough() -> bool:
            a = self._stamps
            return len(a) >= 5 and a[-1] - a[0] >= RATE_CHECK_S * 1000.0

        try:
            self.wait_for("", enough, ANSWER_TIMEOUT_S)
        except FlightError:
            raise FlightError(
                f"{self.where}: ATTITUDE does not arrive (requested {ATTITUDE_HZ:g} Hz)"
            ) from None
        rate = self._attitude_rate_hz()
        if rate < 0.5 * ATTITUDE_HZ:
            raise FlightError(
                f"{self.where}: ATTITUDE arrives at {rate:.0f} Hz (vehicle time), {ATTITUDE_HZ:g} Hz "
                "requested: too coarse to time a dead time of tens of milliseconds"
            )
        if rate < 0.9 * ATTITUDE_HZ:
            self.log(
                f"quadlink characterize: warning: ATTITUDE arrives at {rate:.0f} Hz of {ATTITUDE_HZ:g} Hz"
            )
        try:
            self.wait_for("", lambda: self.session.telemetry.position is not None, ANSWER_TIMEOUT_S)
        except FlightError:
            raise FlightError(
                f"{self.where}: no LOCAL_POSITION_NED: the height hold and the sink watch need it"
            ) from None
        self.note(f"ATTITUDE at {rate:.0f} Hz (vehicle time)")

    def _attitude_rate_hz(self) -> float:
        s0, s1 = self._stamps[0], self._stamps[-1]
        return (len(self._stamps) - 1) * 1000.0 / (s1 - s0) if s1 > s0 else 0.0

    def _in_air(self) -> bool:
        s = self.session
        landed = s.telemetry.landed_state
        if landed in (None, mav.MAV_LANDED_STATE_UNDEFINED):
            return s.armed  # no EXTENDED_SYS_STATE: armed is all we know
        return s.armed and landed != mav.MAV_LANDED_STATE_ON_GROUND

    def _check_airborne(self) -> None:
        """Refuse on the ground unless --takeoff."""
        with contextlib.suppress(FlightError):  # no EXTENDED_SYS_STATE: judged by the armed state
            self.wait_for("", lambda: self.session.telemetry.landed_state is not None, 2.0)
        if self._in_air():
            if self.opts.takeoff_alt_m is not None:
                self.note("already in the air: not taking off (it will hold at the end, not land)")
            return
        if self.opts.takeoff_alt_m is None:
            state = "disarmed" if not self.session.armed else "armed on the ground"
            raise FlightError(
                f"{self.where}: {state}: refusing to step its attitude on the ground; "
                "fly it to a hover first, or give --takeoff ALT_M"
            )

    def _read_parameters(self) -> None:
        s = self.session
        if s.autopilot == ARDUPILOT:
            self._ardupilot_guid_options()
        hover_param = "MPC_THR_HOVER" if s.autopilot == PX4 else "MOT_THST_HOVER"
        if self.opts.hover_throttle is not None:
            self.hover = self.opts.hover_throttle
            return
        p = self._resolve(f"reading {hover_param}", s.read_param(hover_param))
        if not p.ok or p.value is None or not 0.05 < p.value < 0.95:
            raise FlightError(
                f"{self.where}: no hover throttle ({hover_param} unreadable): give --hover-throttle"
            )
        self.hover = float(p.value)
        if s.autopilot == ARDUPILOT:
            self.log(
                f"quadlink characterize: warning: hover throttle from MOT_THST_HOVER ({self.hover:.3f}); "
                "ArduPilot's real hover is often lower (SITL: 0.355 against 0.39): give --hover-throttle "
                "(the height hold trims up to 20 % of it meanwhile)"
            )

    def _ardupilot_guid_options(self) -> None:
        """GUID_OPTIONS bit 3, so that SET_ATTITUDE_TARGET thrust is thrust, read back; as fly."""
        s = self.session
        p = self._resolve("reading GUID_OPTIONS", s.read_param("GUID_OPTIONS"))
        if not p.ok or p.value is None:
            raise FlightError(
                f"{self.where}: GUID_OPTIONS unreadable: refusing (thrust would be a climb rate)"
            )
        value = int(p.value)
        if not value & GUID_OPTIONS_THRUST:
            self._resolve(
                "writing GUID_OPTIONS",
                s.write_param("GUID_OPTIONS", float(value | GUID_OPTIONS_THRUST), integer=True),
            )
            back = self._resolve("reading GUID_OPTIONS", s.read_param("GUID_OPTIONS"))
            if not back.ok or back.value is None or not int(back.value) & GUID_OPTIONS_THRUST:
                raise FlightError(
                    f"{self.where}: GUID_OPTIONS bit 3 did not stick (reads {back.value}): refusing, "
                    "SET_ATTITUDE_TARGET thrust would be read as a climb rate"
                )
            value = int(back.value)
        self.note(f"GUID_OPTIONS {value} (bit 3: thrust is throttle)")

    def _announce(self) -> None:
        segs = plan(self.opts)
        self.plan = segs
        steps_s = segs[-1].end_s + STREAM_BEFORE_OFFBOARD_S
        extra = (
            ", plus the take-off and the landing"
            if self.opts.takeoff_alt_m is not None and not self._in_air()
            else ""
        )
        heading = frames.euler_enu_flu_to_ned_frd(*self._attitude_now())[2]
        self.note(
            f"{len(segs) - 1} steps of {math.degrees(self.opts.angle_rad):g} deg on "
            f"{', '.join(self.opts.axes)}, each held {self.opts.hold_s:g} s: {steps_s:.1f} s of flight"
            f"{extra}; heading {math.degrees(heading) % 360.0:.0f} deg held, hover throttle "
            f"{self.hover:.3f}, sideways drift up to about {drift_m(self.opts):.1f} m"
        )

    def _attitude_now(self) -> tuple[float, float, float]:
        a = self.session.telemetry.attitude
        if a is None:
            return 0.0, 0.0, 0.0
        roll, pitch, yaw = (float(c) for c in a.euler_enu_flu)
        return roll, pitch, yaw

    def _command(self, what: str, send: Callable[[], Pending]) -> None:
        p = self._resolve(what, send())
        if not p.ok:
            raise FlightError(f"{self.where}: {what} refused: {p.error}")

    def _wait_ready(self) -> None:
        """Arming waits for the vehicle's estimate, as fly's pre-flight does (PX4 says ready
        with HOME_POSITION and its pre-arm bit, ArduPilot's EKF needs an origin first)."""
        s = self.session
        next_note = [0.0]

        def ready() -> bool:
            lacks = not_ready(s)
            now = time.monotonic()
            if lacks and now >= next_note[0]:
                next_note[0] = now + 5.0
                s.request_message(mav.MAVLINK_MSG_ID_HOME_POSITION)
                self.note(f"waiting for its position estimate: {', '.join(lacks)}")
            return not lacks

        try:
            self.wait_for("", ready, READY_TIMEOUT_S)
        except FlightError:
            raise FlightError(
                f"{self.where}: not ready to arm after {READY_TIMEOUT_S:g} s: {', '.join(not_ready(s))}"
            ) from None

    def _takeoff(self, alt_m: float) -> None:
        s = self.session
        p = s.telemetry.position
        assert p is not None
        ground_z = float(p.pos_local_enu[2])
        if s.autopilot == PX4 and s.telemetry.home is None:
            s.request_message(mav.MAVLINK_MSG_ID_HOME_POSITION)
            try:
                self.wait_for("", lambda: s.telemetry.home is not None, ANSWER_TIMEOUT_S)
            except FlightError:
                raise FlightError(
                    f"{self.where}: no HOME_POSITION: PX4 takes the take-off altitude above it"
                ) from None
        self._wait_ready()
        if s.autopilot == ARDUPILOT:  # ArduPilot takes off in GUIDED
            self._command("switching to GUIDED", s.set_offboard)
        self._command("arming", lambda: s.arm(True))
        self.took_off = True  # armed: from here on the end is a landing
        self._command(f"take-off to {alt_m:g} m", lambda: s.takeoff(alt_m))
        self.note(f"armed, taking off to {alt_m:g} m")

        def up() -> bool:
            q = s.telemetry.position
            return q is not None and float(q.pos_local_enu[2]) >= ground_z + alt_m - 0.3

        self.wait_for(f"take-off to {alt_m:g} m: not reached", up, 60.0 + 4.0 * alt_m)

    def _engage(self) -> None:
        """Level setpoints for more than a second, then OFFBOARD (PX4) / GUIDED (ArduPilot)."""
        self.phase = STREAMING
        self._start_stream()
        s = self.session
        mode = "OFFBOARD" if s.autopilot == PX4 else "GUIDED"
        for attempt in range(1, OFFBOARD_TRIES + 1):
            self.wait_for(
                "the setpoint stream does not run (telemetry stopped)",
                lambda: (
                    self.stream_first_ms >= 0
                    and self.last_sent_ms - self.stream_first_ms >= STREAM_BEFORE_OFFBOARD_S * 1000
                ),
                ANSWER_TIMEOUT_S,
            )
            p = self._resolve(f"switching to {mode}", s.set_offboard())
            if p.ok:
                break
            if attempt == OFFBOARD_TRIES or p.result != mav.MAV_RESULT_DENIED:
                raise FlightError(f"{self.where}: switching to {mode} refused: {p.error}")
            self.stream_first_ms = -1  # stream afresh, then ask again
        self.wait_for(f"{mode} accepted but not reported", lambda: s.in_offboard, ANSWER_TIMEOUT_S)
        self._offboard_seen = True
        pos = s.telemetry.position
        assert pos is not None
        self.z_start_m = float(pos.pos_local_enu[2])
        assert self.height is not None
        self.height.z_ref_m = self.z_start_m
        self.t0_s = self.vehicle_now_s()
        self.phase = STEPPING
        self.note(f"in {mode}: stepping")

    def _fly_steps(self) -> None:
        assert self.t0_s is not None
        end = self.t0_s + self.plan[-1].end_s
        budget = 30.0 + 10.0 * self.plan[-1].end_s  # wall: a simulator 10x slower than real time
        self.wait_for(
            "the steps did not finish (the vehicle's clock stalled)",
            lambda: self.vehicle_now_s() >= end,
            budget,
        )
        self.t0_s = None  # level from here

    def _hold_name(self) -> str:
        return "AUTO.LOITER" if self.session.autopilot == PX4 else "LOITER"

    def _end(self, land: bool) -> None:
        """Hold (PX4 AUTO.LOITER, ArduPilot LOITER) or land and wait for the disarm; level
        setpoints go on until the autopilot has taken over."""
        self.phase = ENDING
        self.t0_s = None
        s = self.session
        if land:
            self._command("landing", s.land)
            self.streaming = False
            self.note("landing")
            self.wait_for(
                f"still armed after {DISARM_TIMEOUT_S:g} s of landing", lambda: not s.armed, DISARM_TIMEOUT_S
            )
            self.note("landed and disarmed")
            return
        self._command(f"switching to {self._hold_name()}", s.set_hold)
        self.streaming = False
        self.note(f"holding in {self._hold_name()}")

    def _level_then_end(self) -> None:
        """After a stop: level setpoints (by the wall clock if telemetry has gone) only until
        the autopilot's own hold or landing has taken over, which also holds the height our
        thrust may have lost."""
        self.levelling = True
        self._end(land=self.took_off)


# ---------------------------------------------------------------------- the command
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--url",
        required=True,
        help="the vehicle's link: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial device",
    )
    parser.add_argument(
        "--autopilot",
        choices=("auto", "px4", "ardupilot"),
        default="auto",
        help="expected autopilot (default: whichever answers)",
    )
    parser.add_argument(
        "--sysid",
        type=int,
        metavar="N",
        help="the autopilot's system id on a shared link (default: the first heard)",
    )
    parser.add_argument(
        "--angle-deg",
        type=float,
        default=10.0,
        metavar="DEG",
        help="step size [deg], at most 20 (default %(default)g)",
    )
    parser.add_argument(
        "--steps",
        type=int,
        default=2,
        metavar="N",
        help="cycles 0 -> +A -> 0 -> -A -> 0 per axis, 4 steps each (default %(default)s)",
    )
    parser.add_argument(
        "--axes", default="roll,pitch", metavar="AXES", help="roll, pitch or roll,pitch (default %(default)s)"
    )
    parser.add_argument(
        "--hold-s",
        type=float,
        default=1.0,
        metavar="S",
        help="how long each level is held [s, vehicle time], 0.5-5 (default %(default)g)",
    )
    parser.add_argument(
        "--takeoff",
        type=float,
        metavar="ALT_M",
        help="take off to ALT_M [m above the ground] first, and land at the end; without it a "
        "vehicle on the ground is refused",
    )
    parser.add_argument(
        "--hover-throttle",
        type=float,
        metavar="T",
        help="normalized thrust that hovers, 0..1 (default: MPC_THR_HOVER / MOT_THST_HOVER)",
    )
    parser.add_argument(
        "--out",
        metavar="FILE.yaml",
        help="write the model as a flight-config snippet (attitude: {loop, model})",
    )
    parser.add_argument(
        "--tlog", metavar="FILE", help="record every MAVLink message in and out (.tlog, appended to FILE)"
    )
    parser.add_argument(
        "--connect-timeout",
        type=float,
        default=CONNECT_TIMEOUT_S,
        metavar="S",
        help="wall seconds to wait for the autopilot's HEARTBEAT (default %(default)g)",
    )


def options_from_args(args: argparse.Namespace) -> Options:
    opts = Options(
        url=args.url,
        autopilot=args.autopilot,
        sysid=args.sysid,
        angle_rad=math.radians(args.angle_deg),
        steps=args.steps,
        axes=tuple(a.strip() for a in str(args.axes).split(",") if a.strip()),
        hold_s=args.hold_s,
        takeoff_alt_m=args.takeoff,
        hover_throttle=args.hover_throttle,
        out=Path(args.out) if args.out else None,
        tlog=Path(args.tlog) if args.tlog else None,
        connect_timeout_s=args.connect_timeout,
    )
    opts.validate()
    return opts


def report(outcome: Outcome, opts: Options) -> None:
    """The table and the model on stdout; the snippet to --out."""
    print(f"attitude response of {outcome.vehicle}:")
    for line in table_lines(outcome.results):
        print(f"  {line}")
    print("first-order-plus-dead-time fits (tau y' + y = K u(t - L)):")
    for line in model_lines(outcome.results):
        print(f"  {line}")
    model = model_of(outcome.results)
    if model is None:
        return
    dead, tau = model
    model_text = f"{{dead_time_s: {dead:.3f}, time_constant_s: {tau:.3f}}}"
    print(f"config: attitude: {{loop: autopilot, model: {model_text}}}")
    if opts.out is not None and outcome.completed:
        text = yaml_snippet(outcome.results, outcome.vehicle, opts, time.strftime("%Y-%m-%d %H:%M:%S %z"))
        try:
            opts.out.write_text(text, encoding="utf-8")
        except OSError as exc:
            raise QuadlinkError(f"--out {opts.out}: cannot write it: {exc.strerror or exc}") from None
        print(f"wrote {opts.out}")


def run_from_args(args: argparse.Namespace) -> int:
    """``quadlink characterize``: 0 done, 1 a failed run (refused, stopped, not measured),
    130 interrupted (after landing). A second Ctrl-C leaves at once, with a warning."""
    opts = options_from_args(args)
    log: Log = lambda text: print(text, file=sys.stderr, flush=True)  # noqa: E731
    try:
        tlog = TlogWriter(opts.tlog) if opts.tlog is not None else None
    except OSError as exc:
        raise QuadlinkError(f"--tlog {opts.tlog}: cannot open it: {exc.strerror or exc}") from None
    run: Characterization | None = None
    signals_seen: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        signals_seen.append(signum)
        if run is not None and len(signals_seen) == 1:
            run.stop_requested = True  # land, then stop
        else:
            raise KeyboardInterrupt

    old: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        run = Characterization(opts, log, tlog)
        outcome = run.run()
    except KeyboardInterrupt:
        if run is None:
            raise
        s = run.session
        state = f"{'armed' if s.armed else 'disarmed'}, in {s.mode_name}"
        print(
            f"quadlink: warning: interrupted again: {run.where} left {state}, no longer watched "
            "(its own failsafe takes it from here)",
            file=sys.stderr,
        )
        return 130
    finally:
        if tlog is not None:
            tlog.close()
        for sig, handler in old.items():
            signal.signal(sig, handler)
    report(outcome, opts)
    if outcome.interrupted:
        print("INTERRUPTED: the figures above cover the steps flown before Ctrl-C", file=sys.stderr)
        return 130
    measured = all(row.count > 0 for r in outcome.results for row in r.rows)
    if not measured or not outcome.results:
        raise FlightError(
            f"{outcome.vehicle}: flown, but some figure could not be measured on any step (see the table)"
        )
    return 0


__all__ = [
    "Characterization",
    "HeightHold",
    "Options",
    "Segment",
    "add_arguments",
    "analyse",
    "plan",
    "run_from_args",
    "safety_problem",
    "yaml_snippet",
]
