"""The fleet: one process, N vehicles on a simulated clock.

``Fleet`` owns the vehicles (``vehicle.FleetState`` stepped in one batched call), one
``autopilot.Autopilot`` and one ``vehiclelink.VehicleLink`` (codec, ports, fault pipes) per
vehicle, and the tick (``Fleet.tick``): inputs, autopilots, physics, the onboard logs, telemetry.
Its parts, one job each: ``clock`` (pacing, lockstep), ``commands`` (messages in), ``targets``
(autopilot -> physics), ``telemetry`` (messages out, the state as reported, the snapshots the
onboard logs read).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from typing import Any

import numpy as np

from quadlink.control.gains import PAPER
from quadlink.errors import QuadlinkError
from quadlink.plant.disturbances import Loads
from quadlink.plant.dynamics import GRAVITY, plant_params

from .attitude import PATH_ARDUPILOT, PATH_COMPANION, PATH_PX4, new_path, nominal_thrust_ratio
from .autopilot import Autopilot
from .clock import FleetClock
from .commands import FleetCommands
from .config import ATTITUDE_PATHS, FleetConfig
from .faults import REBOOT_S
from .onboardlog.recorder import OnboardLogs
from .personalities import PERSONALITIES, Personality
from .readiness import Readiness
from .snapshot import Kinematics
from .streams import MSG_IDS
from .targets import FleetTargets
from .vehicle import (
    COMPANION_PD,
    COMPANION_RISE,
    IDLE,
    CompanionGains,
    PositionGains,
    advance_path,
    new_state,
)
from .vehiclelink import VehicleLink


class Fleet(FleetClock, FleetCommands, FleetTargets):
    def __init__(self, cfg: FleetConfig, log: Callable[[str], None] | None = None) -> None:
        self.cfg = cfg
        self.log = log or (lambda s: print(s, file=sys.stderr))
        _check_rates(cfg)  # before any port is bound: a refusal leaves nothing open
        personality = self._init_vehicles(cfg)
        self.onboard: OnboardLogs | None = None  # opened last, once the ports are bound
        self._open_links(cfg)
        self._init_tick_state(cfg, personality)
        # Compile (or load) the physics kernels now, not inside the first paced tick.
        s, path = self.state, self.path
        advance_path(0.0, 0, self.h, s, self.companion, self.pos_gains, self.plant, self.loads, path)
        if cfg.onboard_log is not None:
            try:
                self.onboard = OnboardLogs(cfg.onboard_log, cfg.tick_hz, self.snapshot(state=False))
            except QuadlinkError:
                self.close()  # release the ports
                raise

    def _init_vehicles(self, cfg: FleetConfig) -> Personality:
        """The vehicles: their state, airframes, attitude paths, gains, loads and autopilots."""
        n = cfg.n
        spawn = (
            cfg.spawn_enu if cfg.spawn_enu is not None else np.array([[3.0 * i, 0.0, 0.0] for i in range(n)])
        )
        if cfg.attitude not in ATTITUDE_PATHS:
            raise ValueError(f"attitude: expected autopilot or companion, got {cfg.attitude!r}")
        if not math.isfinite(cfg.heading_deg):
            raise ValueError(f"heading_deg: expected a finite number, got {cfg.heading_deg!r}")
        self.readiness = Readiness.of(cfg.personality, cfg.ready_after_s)
        heading_yaw = math.pi / 2 - math.radians(cfg.heading_deg)  # compass -> ENU yaw
        yaw = np.full(n, heading_yaw)
        if cfg.yaw_enu is not None:
            given = np.asarray(cfg.yaw_enu, dtype=np.float64).reshape(n)
            yaw = np.where(np.isnan(given), yaw, given)
        self.spawn = np.asarray(spawn, dtype=np.float64).reshape(n, 3)
        self.state = new_state(self.spawn.copy(), yaw)
        self.plant = plant_params([cfg.airframe] * n)
        # the weight the thrust curve was calibrated for: a payload does not make the motors stronger
        calibrated = self.plant.mass if cfg.calibrated_mass_kg is None else np.full(n, cfg.calibrated_mass_kg)
        self.weight = calibrated * GRAVITY
        companion_path = cfg.attitude == "companion"
        kind = (
            PATH_COMPANION
            if companion_path
            else (PATH_ARDUPILOT if cfg.personality == "ardupilot" else PATH_PX4)
        )
        self.path = new_path(kind, n, cfg.physics_hz, self.weight)
        g = PAPER.attitude
        self.companion = CompanionGains(
            g.lam, g.sigma, g.ks, g.beta, cfg.td_r, np.array([2.0, 2.0, 1.0]), np.array([0.3, 0.3, 0.3])
        )
        self.pos_gains = PositionGains(
            np.array([1.0, 1.0, 1.5]), np.array([2.5, 2.5, 3.0]), math.radians(35.0), 3.0
        )
        self.state.companion[:] = COMPANION_RISE if cfg.companion == "rise" else COMPANION_PD
        z = np.zeros((n, 3))
        self._no_loads = Loads(1e9, z, 0.0, z, np.zeros(0), 0.1, z, z.copy())
        self.loads = cfg.loads or self._no_loads
        self.loads_t0: float | None = 0.0 if cfg.loads_start == "boot" else None
        self._scenario_step0 = 0  # the physics step the loads' clock starts at (set with loads_t0)
        self._streams_restart_due = False  # _restart_streams at _scenario_step0
        personality = PERSONALITIES[cfg.personality]()
        self.autopilots = [self._autopilot(i, personality, companion_path) for i in range(n)]
        return personality

    def _open_links(self, cfg: FleetConfig) -> None:
        """Every vehicle's link, its ports bound (all released if one cannot be)."""
        n = cfg.n
        self.links: list[VehicleLink] = []
        try:
            for i in range(n):
                self.links.append(VehicleLink(cfg, i))
        except OSError:
            self.close()  # release the ports already bound
            raise
        if self.loads_t0 is None:  # cuts wait for the scenario's clock, as the loads do
            for v in self.links:
                v.up.cut_origin = v.down.cut_origin = None

    def _init_tick_state(self, cfg: FleetConfig, personality: Personality) -> None:
        """Simulated time, the tick grid, the estimator's noise and delay, the streams' gates."""
        n = cfg.n
        companion_path = cfg.attitude == "companion"
        self.rng = np.random.default_rng([cfg.seed, 99])
        self._noise: np.ndarray | None = None  # this tick's estimator noise, (vehicles, 5), unit normal
        self.t = 0.0
        self.steps = 0
        self.h = 1.0 / cfg.physics_hz
        self.steps_per_tick = max(1, round(cfg.physics_hz / cfg.tick_hz))
        self.tick_s = self.steps_per_tick * self.h
        self.lockstep_every = round(cfg.tick_hz / cfg.lockstep_hz)
        # The estimator's delay: telemetry reports the state this many ticks old (a ring of states).
        delay_s = 0.0 if companion_path else personality.estimator_delay_s
        self._delay_ticks = round(delay_s / self.tick_s)
        self._past_x = np.repeat(self.state.x[None], self._delay_ticks + 1, axis=0)
        self._x_reported = self._past_x[0] if self._delay_ticks else self.state.x  # what telemetry reads
        # From when each message may be sent (readiness), fixed at boot: looked up per message.
        self._gate_s = {name: self.readiness.gate_s(name) for name in MSG_IDS}
        self.ticks = 0
        self.behind_reported = 0.0
        self.lockstep_timeouts = 0
        self._control: list[tuple[int, dict[str, object]]] = [(IDLE, {}) for _ in range(n)]
        self._by_link = {id(link): v for v in self.links for link in v.links}
        self._kin_cache: dict[int, tuple[int, Kinematics]] = {}
        # Messages sent after a command's COMMAND_ACK, encoded then: a signed packet encoded
        # before the ack and sent after it would carry an older timestamp (refused as a replay).
        self._after_ack: list[Callable[[], bytes]] = []

    def _autopilot(self, i: int, personality: Any, companion_path: bool) -> Autopilot:
        weight = float(self.weight[i])
        ready = dict(ready_s=self.readiness.ready_s, arm_denied_text=self.readiness.arm_denied_text())
        if companion_path:  # the thrust curve and timing the companion has always flown
            return Autopilot(i, personality, self.spawn[i], weight, **ready)  # type: ignore[arg-type]
        path = self.path
        return Autopilot(
            i,
            personality,
            self.spawn[i],
            weight,
            thrust_ratio=lambda d: nominal_thrust_ratio(path, d),
            hover=float(path.p.motors.hover),
            setpoint_latency_s=personality.setpoint_latency_s,
            **ready,  # type: ignore[arg-type]
        )

    # ------------------------------------------------------------------ lifecycle
    def endpoints(self) -> list[str]:
        return [f"vehicle {i} (sysid {v.sysid}): {v.endpoint}" for i, v in enumerate(self.links)]

    def close(self) -> None:
        for v in self.links:
            for link in v.links:
                link.close()
        if self.onboard is not None:
            self.onboard.close()

    def __enter__(self) -> Fleet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def time_boot_ms(self) -> int:
        return round(self.t * 1000.0)

    def tick(self) -> None:
        """One telemetry tick: inputs, autopilot, physics, telemetry."""
        for v in self.links:
            v.rekey(self.t)
            if v.tamper.due("reboot", v.scenario_s(self.t)):
                self._reboot(v)
            if not self.cfg.lockstep:  # in lockstep, links are read at period boundaries only
                self._receive(v)
            for data in v.down.pop_due(self.t):
                if v.booting(self.t):
                    continue  # nobody is listening yet
                for m in v.decode(data):
                    self._handle(v, m)
        self._apply_autopilots()
        loads, t_loads = self._loads_now()
        advance_path(
            t_loads,
            self.steps_per_tick,
            self.h,
            self.state,
            self.companion,
            self.pos_gains,
            self.plant,
            loads,
            self.path,
        )
        if self._delay_ticks:
            ring = len(self._past_x)
            self._past_x[self.ticks % ring] = self.state.x
            self._x_reported = self._past_x[(self.ticks + 1) % ring]  # delay_ticks old
        # Time is a count of physics steps: summing h would drift off the millisecond grid
        # that time_boot_ms, rates and fault windows are read on.
        self.steps += self.steps_per_tick
        self.t = self.steps * self.h
        self.ticks += 1
        if self._streams_restart_due and self.steps >= self._scenario_step0:
            self._streams_restart_due = False
            self._restart_streams()
        if (self.cfg.noise_pos_m or self.cfg.noise_att_rad) and self._scenario_running():
            # One draw per vehicle and tick, whoever reads the estimate (telemetry at any rate,
            # the onboard log): the noise sequence does not depend on who asks. It runs on the
            # scenario's clock, as the loads do: drawn before it, the sequence would shift by
            # the pre-flight's length, and the report a client plans its mission from (the one
            # before the start) would carry noise of the pre-flight's.
            self._noise = self.rng.normal(0.0, 1.0, size=(len(self.autopilots), 5))
        if self.onboard is not None:  # before the telemetry, which clears the status texts
            self.onboard.tick(self.snapshot(state=self.onboard.samples(self.ticks)))
        self._send_telemetry()

    def _loads_now(self) -> tuple[Loads, float]:
        """The loads and their clock. With ``loads_start = offboard`` the scenario's times
        count from the tick at which every vehicle is armed in its offboard mode, so that a
        client's preflight does not eat the disturbances' schedule."""
        if self.loads_t0 is None:
            offboard = ("OFFBOARD", "GUIDED", "GUIDED_NOGPS")
            if all(ap.armed and ap.mode in offboard for ap in self.autopilots):
                # In lockstep, from the next control boundary: the first telemetry a client
                # sees with the whole fleet offboard is then the loads' t = 0.
                every = self.lockstep_every * self.steps_per_tick  # physics steps a period
                self._scenario_step0 = (self.steps // every + 1) * every if self.cfg.lockstep else self.steps
                t0 = self._scenario_step0 * self.h
                self.loads_t0 = t0
                self._streams_restart_due = True
                for v in self.links:  # link cuts run on the same scenario clock
                    v.up.cut_origin = v.down.cut_origin = t0
                self.log(f"sitl-mock: scenario clock starts at t = {t0:.3f} s (the whole fleet is offboard)")
                for ap in self.autopilots:  # for clients that line their metrics up with it
                    ap.say(6, f"scenario t0 {round(t0 * 1000.0)} ms")
            else:
                return self._no_loads, 0.0
        if self.steps < self._scenario_step0:
            return self._no_loads, 0.0
        # A count of steps since the start, not a difference of two times: the loads' clock
        # must not round by how long the pre-flight took
        return self.loads, (self.steps - self._scenario_step0) * self.h

    def _scenario_running(self) -> bool:
        return self.loads_t0 is not None and self.steps >= self._scenario_step0

    def _restart_streams(self) -> None:
        """At the scenario clock's start (a client's whole fleet offboard), what is random or
        periodic starts afresh, so that the flight from here on depends on the seed alone and
        not on how many ticks and packets the pre-flight took (their number follows the wall
        clock until a lockstep client answers): each vehicle's fault pipes draw from new
        streams of (seed, purpose, vehicle), and the telemetry streams that are not
        lockstep's are all due now."""
        seed = self.cfg.seed
        for i, v in enumerate(self.links):
            v.up.rng = scenario_rng(seed, UP_STREAM, i)
            v.down.rng = scenario_rng(seed, DOWN_STREAM, i)
            v.next_due = dict.fromkeys(v.next_due, self.t)
            v.paused_due.clear()
            for name, hz in v.intervals.items():
                if hz <= 0.0:
                    v.pause_stream(name)  # (due now, once it is turned on again)

    def _reboot(self, v: VehicleLink) -> None:
        """The autopilot restarts. In the air that means its motors stop: a flight controller
        that reboots drives no ESC until it has booted (seconds), so the vehicle falls where it
        was and comes back disarmed wherever it landed; nothing keeps it flying meanwhile.
        Its clock starts again when it has booted, its streams are at their defaults, its
        sequence numbers start at 0, what it had queued to send is gone. (Its local origin
        stays where it was: the mock's estimator knows where it is at once.)"""
        i = v.sysid - 1
        personality = PERSONALITIES[self.cfg.personality]()
        self.autopilots[i] = self._autopilot(i, personality, self.path.p.kind == PATH_COMPANION)
        v.booting_until = self.t + REBOOT_S
        v.boot_t = v.booting_until
        v.mav.seq = 0
        v.intervals = dict(v.default_rates)
        v.next_due = dict.fromkeys(v.default_rates, 0.0)
        v.paused_due.clear()
        v.up.clear()
        v.lockstep_packets.clear()
        v.engaged = False
        v.released_stamp_ms = v.answered_ms = -1
        self.log(f"sitl-mock: vehicle {i} reboots at t = {self.t:.3f} s (back at {v.booting_until:.3f} s)")


# What each random stream restarted at the scenario clock's start is for (scenario_rng)
UP_STREAM, DOWN_STREAM = 1, 2
_SCENARIO_WORD = 1000  # no vehicle index (scenario.MAX_VEHICLES): apart from the boot streams


def scenario_rng(seed: int, purpose: int, vehicle: int) -> np.random.Generator:
    """A random stream from the scenario clock's start on: from the seed, what it is for and
    whose alone."""
    return np.random.default_rng([seed, _SCENARIO_WORD, purpose, vehicle])


def _check_rates(cfg: FleetConfig) -> None:
    """The physics steps a whole number of times per tick, and a lockstep period is a whole
    number of ticks. Raises ValueError."""
    per_tick = cfg.physics_hz / cfg.tick_hz
    per_period = cfg.tick_hz / cfg.lockstep_hz
    if not (per_tick >= 1 and per_tick.is_integer() and per_period >= 1 and per_period.is_integer()):
        raise ValueError(
            f"physics {cfg.physics_hz:g} Hz, ticks {cfg.tick_hz:g} Hz and lockstep "
            f"{cfg.lockstep_hz:g} Hz must divide one another evenly"
        )
