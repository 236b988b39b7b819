"""The phases of one ``quadlink characterize`` run (DESIGN.md s6): connect, set up the
streams, refuse on the ground unless told to take off, read the parameters, take off, stream
level setpoints, switch to OFFBOARD/GUIDED, step, and hold or land. The loop they run on (the
link, the setpoint stream, the watch) is ``steploop``'s; see ``characterize`` for the whole."""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

from quadlink.model import frames

from ..errors import FlightError
from ..mavlink import mav
from ..mavlink.session import ARDUPILOT, PX4, Pending
from .checks import not_ready
from .preflight import GUID_OPTIONS_THRUST
from .steploop import ANSWER_TIMEOUT_S, CONNECTING, ENDING, STEPPING, STREAMING, SafetyStopError, StepLoop
from .steptest import AxisResult, analyse, drift_m, plan

ATTITUDE_HZ = 100.0  # the reference test's sampling
POSITION_HZ = 50.0  # LOCAL_POSITION_NED: the height hold and the sink watch
EXT_STATE_HZ = 2.0  # EXTENDED_SYS_STATE: on the ground or in the air
RATE_CHECK_S = 0.5  # vehicle seconds of ATTITUDE the rate check looks at
STREAM_BEFORE_OFFBOARD_S = 1.2  # PX4 takes OFFBOARD only from a stream older than 1 s
OFFBOARD_TRIES = 3
READY_TIMEOUT_S = 90.0  # ArduPilot SITL needs 35-40 s for its EKF origin
DISARM_TIMEOUT_S = 120.0


@dataclass
class Outcome:
    results: list[AxisResult]
    completed: bool  # every step flown
    interrupted: bool
    vehicle: str


class Characterization(StepLoop):
    """One vehicle's step test over one link. ``run()`` does it all; see ``characterize``."""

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
