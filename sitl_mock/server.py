"""The MAVLink side of the fleet: one endpoint per vehicle, telemetry streams, commands,
parameters and setpoints, on a simulated clock.

``Fleet`` owns the vehicles (``vehicle.FleetState`` stepped in one batched call), one
``autopilot.Autopilot`` and one pymavlink codec per vehicle, and the links with their fault
pipes. ``Fleet.tick()`` advances simulated time by one telemetry tick; ``Fleet.run()`` paces
ticks to the wall clock (times ``speedup``) or, in lockstep, to the clients' answers.
"""

from __future__ import annotations

import math
import select
import struct
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from quadlink.control.gains import PAPER
from quadlink.errors import QuadlinkError
from quadlink.plant.disturbances import Loads
from quadlink.plant.dynamics import GRAVITY, Airframe, plant_params

from . import frames, signing
from .attitude import PATH_ARDUPILOT, PATH_COMPANION, PATH_PX4, new_path, nominal_thrust_ratio
from .autopilot import (
    ACCEPTED,
    DENIED,
    FAILED,
    PERSONALITIES,
    UNSUPPORTED,
    Autopilot,
    Setpoint,
    setpoint_from_attitude_target,
)
from .faults import CLOCK_JUMP_MS, NONE, REBOOT_S, Faults, FaultyPipe, Tamper
from .geodesy import wire_position
from .links import TcpServerLink, UdpLink
from .motors import throttle_for
from .onboardlog import OnboardLogs
from .readiness import Readiness
from .vehicle import (
    ATTITUDE,
    CLIMB_RATE,
    COMPANION_PD,
    COMPANION_RISE,
    IDLE,
    POSITION,
    TORQUE,
    CompanionGains,
    PositionGains,
    _restart_companion,
    advance_path,
    new_state,
)

LAND_SPEED_HIGH = 1.5  # m/s above LAND_ALT
LAND_SPEED = 0.7  # m/s below it
LAND_ALT = 5.0  # m
MAX_RATE_HZ = 250.0
ENGAGE_WINDOW_MS = 2000  # lockstep: answers this stale still engage a vehicle
TWIN_CLOCK_LAG_S = 0.25  # dup_sysid: the second talker booted this much after the vehicle
TWIN_SEQ_GAP = 128  # ... and its sequence counter its own, half the range from the vehicle's

# Default streams [Hz], close to what PX4 SITL's onboard link and ArduPilot SITL send.
DEFAULT_RATES = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 2.0,
    "ATTITUDE": 50.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 50.0,
    "GLOBAL_POSITION_INT": 10.0,
    "ATTITUDE_TARGET": 10.0,
    "HOME_POSITION": 0.5,
}
# ArduPilot's own streams on top (EKF_STATUS_REPORT is in its EXTRA3 group, 1 Hz in SITL).
ARDUPILOT_RATES = {"EKF_STATUS_REPORT": 1.0}
MSG_IDS = {name: getattr(mav, f"MAVLINK_MSG_ID_{name}") for name in (*DEFAULT_RATES, *ARDUPILOT_RATES)}
MSG_NAMES = {v: k for k, v in MSG_IDS.items()}
ATTITUDE_PATHS = ("autopilot", "companion")


@dataclass
class FleetConfig:
    n: int = 1
    personality: str = "px4"
    speedup: float = 1.0
    base_port: int | None = None  # 14540 (px4) or 5760 (ardupilot) when None
    host: str = "127.0.0.1"
    signing_key: bytes | None = None
    faults: list[tuple[Faults, Faults]] | None = None  # (up, down) per vehicle
    lockstep: bool = False
    lockstep_hz: float = 50.0
    lockstep_timeout_s: float = 1.0
    physics_hz: float = 2000.0
    tick_hz: float = MAX_RATE_HZ
    # autopilot: each vehicle flies its autopilot's own attitude and thrust path (sitl_mock.attitude);
    # companion: the companion loop a vehicle carrying quadlink hosts (``companion`` picks it)
    attitude: str = "autopilot"
    companion: str = "rise"  # rise | stock
    td_r: float = 20.0
    spawn_enu: np.ndarray | None = None  # (n, 3); default: a row 3 m apart
    yaw_enu: np.ndarray | None = None  # (n,) rad, ENU; NaN entries (or None): heading_deg
    heading_deg: float = 0.0  # compass, 0 = north (as SITL boots), for every vehicle yaw_enu leaves open
    ready_after_s: float | None = (
        None  # estimate valid after [s]; None: the personality's (sitl_mock.readiness)
    )
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    loads: Loads | None = None
    loads_start: str = "boot"  # boot | offboard: the loads' clock starts when the whole fleet is offboard
    noise_pos_m: float = 0.0
    noise_att_rad: float = 0.0
    seed: int = 1
    airframe: Airframe = field(default_factory=Airframe)
    onboard_log: str | None = None  # folder for each vehicle's onboard log (sitl_mock.onboardlog)

    def gcs_port(self) -> int:
        """Where every PX4 vehicle's ground-station link sends: P + 10 (PX4 SITL's 14550). With
        more than 10 vehicles that is vehicle 10's offboard port (as on real PX4 SITL), so the
        ground station moves past the listen range."""
        base = self.base_port or 14540
        return base + 10 if self.n <= 10 else base + 2 * max(40, self.n)

    def endpoint_ports(self, i: int) -> tuple[int, int]:
        """(vehicle listens, vehicle sends to) for PX4; (tcp port, 0) for ArduPilot."""
        if self.personality == "ardupilot":
            return (self.base_port or 5760) + 10 * i, 0
        # PX4 SITL listens 40 ports above where it sends; above 40 vehicles the two ranges
        # would overlap, so the listen range moves up to start after the last send port.
        base = self.base_port or 14540
        return base + max(40, self.n) + i, base + i


class _Sink:
    """pymavlink writes encoded packets into this; the server takes them out."""

    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.packets.append(bytes(data))


@dataclass
class Counters:
    received: int = 0
    bad_data: int = 0  # bad CRC, truncated, unknown message id, bad or missing signature
    not_for_us: int = 0
    nonsense: int = 0  # decoded, but values out of range (NaN quaternion, thrust > 1, ...)
    signature_rejected: int = 0  # refused by signing.Signer: unsigned, another key, replayed, too old
    refused: dict[str, int] = field(default_factory=dict)  # ... by verdict


class _Signing(mav.MAVLinkSigning):  # type: ignore[misc]
    """pymavlink signs what the vehicle sends with our timestamp (signing.Signer's)."""

    def __init__(self, signer: signing.Signer) -> None:
        super().__init__()
        self.signer = signer
        self.secret_key = signer.key
        self.link_id = 1
        self.sign_outgoing = True

    @property  # type: ignore[override]
    def timestamp(self) -> int:
        signer = getattr(self, "signer", None)
        return signer.outgoing() if signer is not None else 0

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        signer = getattr(self, "signer", None)
        if signer is not None:
            signer.used(value)  # sign_packet: the one sent plus one


class VehicleLink:
    """One vehicle's MAVLink codec, link and fault pipes."""

    def __init__(self, fleet: Fleet, i: int) -> None:
        cfg = fleet.cfg
        self.sysid = i + 1
        self.key = cfg.signing_key
        self.sink = _Sink()
        self.mav = mav.MAVLink(self.sink, srcSystem=self.sysid, srcComponent=1)
        self.mav.robust_parsing = True
        # Outgoing: pymavlink signs with signing.Signer's timestamp. Incoming: signing.Signer
        # judges every packet, signature first; pymavlink's own check (which records a
        # stream's timestamp before it verifies) is replaced.
        self.signer: signing.Signer | None = None
        self.checker: signing.Signer | None = None
        if cfg.signing_key is not None:
            self.signer = signing.Signer(cfg.signing_key)
            self.checker = self.signer
            self.mav.signing = _Signing(self.signer)
            self.mav.check_signature = self._check_signature
            self.mav.signing.allow_unsigned_callback = self._unsigned
        self._judged = False
        listen, remote = cfg.endpoint_ports(i)
        self.links: list[UdpLink | TcpServerLink]
        self.datagrams = cfg.personality != "ardupilot"
        if cfg.personality == "ardupilot":
            self.links = [TcpServerLink((cfg.host, listen))]
            self.endpoint = f"tcp:{cfg.host}:{self.links[0].local[1]}"
        else:
            # PX4 SITL has two links an instance: the offboard API's (14540 + i) and the
            # ground station's, which every instance sends to 14550 from 18570 + i.
            base = cfg.base_port or 14540
            self.links = [
                UdpLink((cfg.host, listen), (cfg.host, remote)),
                UdpLink((cfg.host, base + 4030 + i), (cfg.host, cfg.gcs_port())),
            ]
            self.endpoint = (
                f"udp {cfg.host}:{self.links[0].local[1]} -> {cfg.host}:{remote} "
                f"(ground station link {cfg.host}:{self.links[1].local[1]} -> {cfg.host}:{cfg.gcs_port()})"
            )
        up, down = cfg.faults[i] if cfg.faults else (NONE, NONE)
        rng = np.random.default_rng([cfg.seed, i])
        self.up = FaultyPipe(up, rng)
        self.down = FaultyPipe(down, np.random.default_rng([cfg.seed, i, 1]))
        self.tamper = Tamper(up)
        self.boot_t = 0.0  # the simulated time its clock counts from (a reboot moves it)
        self.booting_until = -math.inf  # rebooting: silent, deaf, until then
        self.twin: Any = None  # dup_sysid: the second talker's codec, made when it first talks
        self.twin_next_hb = 0.0
        # spoof_heartbeat: a forger's codec, its own sequence counter (it cannot know ours)
        self.forger = mav.MAVLink(self.sink, srcSystem=self.sysid, srcComponent=1)
        self.forger.seq = 200
        self.counters = Counters()
        self.default_rates = {**DEFAULT_RATES, **(ARDUPILOT_RATES if cfg.personality == "ardupilot" else {})}
        self.intervals = dict(self.default_rates)
        self.next_due = dict.fromkeys(self.default_rates, 0.0)
        self.text_id = 0  # STATUSTEXT.id of the last text sent in chunks
        self.released_stamp_ms = -1  # newest lockstep telemetry the client has been given
        self.answered_ms = -1  # newest telemetry stamp a setpoint has echoed
        self.engaged = False  # a lockstep client answers this vehicle: wait for it
        self.lockstep_packets: dict[bytes, int] = {}  # LOCAL_POSITION_NED in the up pipe -> stamp
        self._peek = mav.MAVLink(None)
        self._peek.robust_parsing = True
        self.encode_errors = 0

    def clock_ms(self, t: float) -> int:
        """Its time_boot_ms at simulated time t: from its (last) boot, at its crystal's rate."""
        return round((t - self.boot_t) * 1000.0 * (1.0 + self.up.faults.drift * 1e-6))

    def clock_ns(self, t: float) -> int:
        return int((t - self.boot_t) * 1e9 * (1.0 + self.up.faults.drift * 1e-6))

    def scenario_s(self, t: float) -> float | None:
        """t on the faults' clock (the cuts'), None before it starts."""
        origin = self.up.cut_origin
        return None if origin is None else t - origin

    def booting(self, t: float) -> bool:
        return t < self.booting_until

    def decode(self, data: bytes) -> list[Any]:
        if self.datagrams:
            # A UDP datagram holds whole packets: a truncated one must not swallow the start
            # of the next datagram, as it would in a byte stream.
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            self.mav.expected_length = mav.HEADER_LEN_V1 + 2
            self.mav.have_prefix_error = False
        msgs = self.mav.parse_buffer(data) or []
        out = []
        for m in msgs:
            if m.get_type() != "BAD_DATA":
                out.append(m)
            elif getattr(m, "reason", "") != "Invalid signature":  # those are counted as refused
                self.counters.bad_data += 1
        return out

    def _check_signature(self, msgbuf: bytearray, _sys: int, _comp: int) -> bool:
        assert self.checker is not None
        verdict = self.checker.judge(msgbuf)
        self._judged = verdict != signing.OK  # pymavlink asks _unsigned next: not counted twice
        if verdict != signing.OK:
            self._refuse(verdict)
        return verdict == signing.OK

    def _unsigned(self, _mav: Any, _msg_id: int) -> bool:
        """pymavlink asks this for an unsigned packet, and for a signed one refused above."""
        if not self._judged:
            self._refuse(signing.NOT_SIGNED)
        self._judged = False
        return False

    def _refuse(self, verdict: str) -> None:
        c = self.counters
        c.signature_rejected += 1
        c.refused[verdict] = c.refused.get(verdict, 0) + 1

    def rekey(self, t: float) -> None:
        """A ``rekey`` fault: from its time on, this vehicle signs (up) or checks (down) with
        another key."""
        if self.signer is None or self.key is None:
            return
        if self.up.rekeyed_at(t) and self.signer.key == self.key:
            self.signer = signing.Signer(signing.rekeyed(self.key), local=self.signer.local)
            self.mav.signing.signer = self.signer
            self.mav.signing.secret_key = self.signer.key
        if self.down.rekeyed_at(t) and self.checker is not None and self.checker.key == self.key:
            self.checker = signing.Signer(signing.rekeyed(self.key), local=self.checker.local)

    def encode(self, send: Callable[..., None], *args: Any) -> bytes:
        send(*args)
        return self.sink.packets.pop()

    def peek(self, data: bytes) -> list[Any]:
        """Decode without touching the vehicle's codec (signatures, sequence numbers); on a
        signing vehicle only what its key signed (a forged packet answers nothing)."""
        if self.datagrams:
            self._peek.buf = bytearray()
            self._peek.buf_index = 0
            self._peek.expected_length = mav.HEADER_LEN_V1 + 2
        try:
            msgs = [m for m in (self._peek.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        except Exception:  # a broken packet is simply not an answer
            return []
        if self.checker is not None:
            key = self.checker.key
            msgs = [m for m in msgs if signing.genuine(key, m.get_msgbuf())]
        return msgs


class Fleet:
    def __init__(self, cfg: FleetConfig, log: Callable[[str], None] | None = None) -> None:
        self.cfg = cfg
        self.log = log or (lambda s: print(s, file=sys.stderr))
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
        self.weight = self.plant.mass * GRAVITY
        companion_path = cfg.attitude == "companion"
        kind = (
            PATH_COMPANION
            if companion_path
            else (PATH_ARDUPILOT if cfg.personality == "ardupilot" else PATH_PX4)
        )
        self.path = new_path(kind, n, cfg.physics_hz)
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
        personality = PERSONALITIES[cfg.personality]()
        self.autopilots = [self._autopilot(i, personality, companion_path) for i in range(n)]
        self.onboard: OnboardLogs | None = None  # opened last, once the ports are bound
        self.links: list[VehicleLink] = []
        try:
            for i in range(n):
                self.links.append(VehicleLink(self, i))
        except OSError:
            self.close()  # release the ports already bound
            raise
        if self.loads_t0 is None:  # cuts wait for the scenario's clock, as the loads do
            for v in self.links:
                v.up.cut_origin = v.down.cut_origin = None
        self.rng = np.random.default_rng([cfg.seed, 99])
        self._noise: np.ndarray | None = None  # this tick's estimator noise, (vehicles, 5), unit normal
        self.t = 0.0
        self.steps = 0
        self.h = 1.0 / cfg.physics_hz
        self.steps_per_tick = max(1, round(cfg.physics_hz / cfg.tick_hz))
        self.tick_s = self.steps_per_tick * self.h
        per_tick = cfg.physics_hz / cfg.tick_hz
        per_period = cfg.tick_hz / cfg.lockstep_hz
        if not (per_tick >= 1 and per_tick.is_integer() and per_period >= 1 and per_period.is_integer()):
            raise ValueError(
                f"physics {cfg.physics_hz:g} Hz, ticks {cfg.tick_hz:g} Hz and lockstep "
                f"{cfg.lockstep_hz:g} Hz must divide one another evenly"
            )
        self.lockstep_every = round(per_period)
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
        self._kin_cache: dict[int, tuple[int, _Kin]] = {}
        # Messages sent after a command's COMMAND_ACK, encoded then: a signed packet encoded
        # before the ack and sent after it would carry an older timestamp (refused as a replay).
        self._after_ack: list[Callable[[], bytes]] = []
        # Compile (or load) the physics kernels now, not inside the first paced tick.
        s, path = self.state, self.path
        advance_path(0.0, 0, self.h, s, self.companion, self.pos_gains, self.plant, self.loads, path)
        if cfg.onboard_log is not None:
            try:
                self.onboard = OnboardLogs(cfg.onboard_log, self)
            except QuadlinkError:
                self.close()  # release the ports
                raise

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

    # ------------------------------------------------------------------ the loop
    def run(self, should_stop: Callable[[], bool], duration_s: float | None = None) -> None:
        self._anchor = (time.perf_counter(), self.t)
        while not should_stop() and (duration_s is None or self.t < duration_s):
            boundary = self.ticks % self.lockstep_every == 0
            if self.cfg.lockstep and boundary and any(v.engaged for v in self.links):
                self._await_answers(should_stop)
                self._anchor = (time.perf_counter(), self.t)
            self.tick()
            if not (self.cfg.lockstep and any(v.engaged for v in self.links)):
                self._pace()

    def _pace(self) -> None:
        wall0, t0 = self._anchor
        target = wall0 + (self.t - t0) / self.cfg.speedup
        polled = False
        while True:
            now = time.perf_counter()
            if now >= target:
                break
            self._poll(min(target - now, 0.005))
            polled = True
        if not polled:
            # Behind real time there is no time left to wait in, but the links are read nowhere
            # else (a lockstep fleet's, until it is engaged): without this, nobody is heard (a
            # loaded machine left every client's first commands unanswered, lockstep or not).
            self._poll(0.0)
        behind = time.perf_counter() - target
        if behind > 0.1:
            if time.perf_counter() - self.behind_reported > 5.0:
                self.behind_reported = time.perf_counter()
                self.log(
                    f"sitl-mock: falling behind: simulated time runs slower than {self.cfg.speedup:g}x "
                    f"real time (t = {self.t:.1f} s, {behind:.2f} s behind)"
                )
            # Start again from here rather than catch up in a burst clients would choke on.
            self._anchor = (time.perf_counter(), self.t)

    def _await_answers(self, should_stop: Callable[[], bool]) -> None:
        """Lockstep: read the links until every engaged vehicle has an answer to the newest
        telemetry it released. Everything read here is applied at this boundary."""
        deadline = time.perf_counter() + self.cfg.lockstep_timeout_s
        while not should_stop():
            self._poll(0.0)
            waiting = [v for v in self.links if v.engaged and v.answered_ms < v.released_stamp_ms]
            if not waiting:
                return
            if time.perf_counter() > deadline:
                self.lockstep_timeouts += 1
                names = ", ".join(str(v.sysid - 1) for v in waiting)
                self.log(
                    f"sitl-mock: lockstep: no setpoint answering t = {waiting[0].released_stamp_ms} ms "
                    f"from vehicle(s) {names} within {self.cfg.lockstep_timeout_s:g} s; not waiting "
                    "for them until they answer again"
                )
                for v in waiting:
                    v.engaged = False
                return
            self._poll(0.002)

    def _poll(self, timeout: float) -> None:
        # A TCP link is its listener plus one socket per client: wait on all of them.
        by_fd: dict[int, UdpLink | TcpServerLink] = {}
        for v in self.links:
            for link in v.links:
                fds = link.filenos() if isinstance(link, TcpServerLink) else [link.fileno()]
                for fd in fds:
                    by_fd[fd] = link
        readable, _, _ = select.select(list(by_fd), [], [], max(0.0, timeout))
        for link in {id(by_fd[fd]): by_fd[fd] for fd in readable}.values():
            self._receive_from(self._by_link[id(link)], link)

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
        if self.cfg.noise_pos_m or self.cfg.noise_att_rad:
            # One draw per vehicle and tick, whoever reads the estimate (telemetry at any rate,
            # the onboard log): the noise sequence does not depend on who asks.
            self._noise = self.rng.normal(0.0, 1.0, size=(len(self.autopilots), 5))
        if self.onboard is not None:  # before the telemetry, which clears the status texts
            self.onboard.tick(self)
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
                period = self.lockstep_every * self.tick_s
                t0 = (math.floor(self.t / period + 1e-9) + 1) * period if self.cfg.lockstep else self.t
                self.loads_t0 = t0
                for v in self.links:  # link cuts run on the same scenario clock
                    v.up.cut_origin = v.down.cut_origin = t0
                self.log(f"sitl-mock: scenario clock starts at t = {t0:.3f} s (the whole fleet is offboard)")
                for ap in self.autopilots:  # for clients that line their metrics up with it
                    ap.say(6, f"scenario t0 {round(t0 * 1000.0)} ms")
            else:
                return self._no_loads, 0.0
        if self.t < self.loads_t0 - 1e-9:
            return self._no_loads, 0.0
        return self.loads, self.t - self.loads_t0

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
        v.up.clear()
        v.lockstep_packets.clear()
        v.engaged = False
        v.released_stamp_ms = v.answered_ms = -1
        self.log(f"sitl-mock: vehicle {i} reboots at t = {self.t:.3f} s (back at {v.booting_until:.3f} s)")

    def _receive(self, v: VehicleLink) -> None:
        for link in v.links:
            self._receive_from(v, link)

    def _receive_from(self, v: VehicleLink, link: UdpLink | TcpServerLink) -> None:
        for data in link.recv():
            if self.cfg.lockstep:
                self._note_answers(v, data)
            v.down.push(self.t, data)

    def _note_answers(self, v: VehicleLink, data: bytes) -> None:
        # Peek at setpoints as they reach the socket (before the down-link faults), so that
        # lockstep waits for the answer, not for its injected delay. Only an echo of the
        # newest released stamp is an answer; garbage or a client's own clock is not.
        for m in v.peek(data):
            kind = m.get_type()
            if getattr(m, "target_system", v.sysid) not in (0, v.sysid):
                continue
            if kind == "SET_ATTITUDE_TARGET" and setpoint_from_attitude_target(m, self.t) is None:
                continue  # nonsense (a NaN quaternion) is refused, so it answers nothing either
            if kind in ("SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED"):
                stamp = int(m.time_boot_ms)
            elif kind == "SET_ACTUATOR_CONTROL_TARGET":
                stamp = int(m.time_usec) // 1000
            else:
                continue
            if stamp == v.released_stamp_ms:
                v.answered_ms = stamp
                v.engaged = True
            elif not v.engaged and 0 < v.released_stamp_ms - stamp <= ENGAGE_WINDOW_MS:
                # A client answering telemetry a little old: a free-running fleet outpaces
                # its first answers. Engage now; the next boundary waits for the newest.
                v.engaged = True

    # ------------------------------------------------------------------ autopilot -> physics
    def _apply_autopilots(self) -> None:
        s = self.state
        for i, ap in enumerate(self.autopilots):
            ap.update(self.t, bool(s.landed[i]), bool(s.crashed[i]), s.x[i, 0:3])
            mode, what = ap.control(s.x[i, 0:3], float(s.x[i, 8]))
            previous = self._control[i]
            self._control[i] = (mode, what)
            self._set_row(i, mode, what, changed=(mode != previous[0] or what.keys() != previous[1].keys()))

    def _set_row(self, i: int, mode: int, what: dict[str, Any], changed: bool) -> None:
        s = self.state
        s.mode[i] = mode
        if mode == POSITION:
            if "land" in what:
                # Descend where it is: fast high up, slowly for the last metres (PX4's
                # MPC_LAND_ALT / MPC_LAND_SPEED, ArduPilot's LAND_SPEED_HIGH / LAND_SPEED).
                if changed:
                    s.pos_target[i] = s.x[i, 0:3]
                height = s.x[i, 2] - s.ground_z[i]
                s.pos_target[i, 2] = s.x[i, 2]
                s.vel_target[i] = (0.0, 0.0, -(LAND_SPEED_HIGH if height > LAND_ALT else LAND_SPEED))
            elif "target" in what:
                x, y, z = what["target"]  # type: ignore[misc]
                if not math.isnan(x):
                    s.pos_target[i] = (x, y, z)
                elif changed:  # takeoff: climb where it stands to z above its ground
                    s.pos_target[i] = (s.x[i, 0], s.x[i, 1], s.ground_z[i] + z)
                s.vel_target[i] = 0.0
            elif changed:  # hold where it is
                s.pos_target[i] = s.x[i, 0:3]
                s.vel_target[i] = 0.0
        elif mode == ATTITUDE and "rates" in what:
            if changed:
                s.sp_eta[i] = s.x[i, 6:9]
            s.sp_eta[i] += (
                frames.euler_rates_of(float(s.sp_eta[i, 0]), float(s.sp_eta[i, 1]), what["rates"])
                * self.tick_s
            )  # type: ignore[arg-type]
            s.sp_thrust[i] = what["thrust"]  # type: ignore[assignment]
            s.sp_throttle[i] = what["throttle"]  # type: ignore[assignment]
        elif mode in (ATTITUDE, CLIMB_RATE):
            s.sp_eta[i] = what["eta"]  # type: ignore[assignment]
            if mode == ATTITUDE:
                s.sp_thrust[i] = what["thrust"]  # type: ignore[assignment]
                s.sp_throttle[i] = what["throttle"]  # type: ignore[assignment]
            else:
                s.vel_target[i] = (0.0, 0.0, what["climb"])  # type: ignore[assignment]
        elif mode == TORQUE:
            s.sp_torque[i] = what["torque"]  # type: ignore[assignment]
            s.sp_thrust[i] = what["thrust"]  # type: ignore[assignment]
        if changed and mode != IDLE:
            s.yaw_target[i] = s.x[i, 8]
            s.vel_int[i] = 0.0
            if mode == POSITION:
                s.sp_eta[i] = (0.0, 0.0, s.x[i, 8])
            _restart_companion(s, i, self.companion)

    # ------------------------------------------------------------------ messages in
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
        if interval_us == -1:
            v.intervals[name] = 0.0
        elif interval_us == 0:
            v.intervals[name] = v.default_rates[name]
        elif 1e6 / MAX_RATE_HZ <= interval_us <= 60e6:
            v.intervals[name] = 1e6 / interval_us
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

    # ------------------------------------------------------------------ messages out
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

    def _kinematics(self, i: int) -> _Kin:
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
        kin = _Kin(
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
        i = v.sysid - 1
        s = self.state
        ap = self.autopilots[i]
        ms = v.clock_ms(self.t)
        k = self._kinematics(i)
        roll, pitch, yaw = k.euler
        rates = k.rates_frd
        pos_ned, vel_ned = k.pos_ned, k.vel_ned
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
        if name == "ATTITUDE":
            return v.encode(m.attitude_send, ms, roll, pitch, yaw, *rates)
        if name == "ATTITUDE_QUATERNION":
            return v.encode(m.attitude_quaternion_send, ms, *k.quat, *rates, [0.0, 0.0, 0.0, 0.0])
        if name == "LOCAL_POSITION_NED":
            return v.encode(m.local_position_ned_send, ms, *pos_ned, *vel_ned)
        if name == "GLOBAL_POSITION_INT":
            lat, lon, alt = self.geodetic(np.array(k.pos_enu))
            rel = -pos_ned[2] * 1000.0
            hdg = round(math.degrees(yaw) % 360.0 * 100.0) % 36000
            return v.encode(
                m.global_position_int_send,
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
            return v.encode(m.attitude_target_send, ms, 0b00000111, q, 0.0, 0.0, 0.0, min(1.0, thrust))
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
        if name == "EKF_STATUS_REPORT":
            good = self.readiness.ready(self.t)
            var = 0.02 if good else 0.0  # what a settled EKF3 reports in SITL
            flags = self.readiness.ekf_flags(self.t)
            return v.encode(m.ekf_status_report_send, flags, var, var, var, var if good else 0.0, 0.0, 0.0)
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

    def geodetic(self, pos_enu: np.ndarray) -> tuple[int, int, float]:
        """(lat 1e7 deg, lon 1e7 deg, alt m) of a world-ENU point, on WGS-84 (sitl_mock.geodesy)."""
        return wire_position(pos_enu, (self.cfg.home_lat_deg, self.cfg.home_lon_deg, self.cfg.home_alt_m))


def _clamp(value: float, bits: int) -> int:
    """A rounded value that fits a signed field of ``bits`` + 1 bits."""
    limit = (1 << bits) - 1
    return int(max(-limit, min(limit, round(value)))) if math.isfinite(value) else 0


class _Kin(NamedTuple):
    pos_ned: tuple[float, float, float]
    vel_ned: tuple[float, float, float]
    euler: tuple[float, float, float]
    rates_frd: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    pos_enu: tuple[float, float, float]


_HANDLERS: dict[str, Callable[[Fleet, VehicleLink, Any], None]] = {
    "COMMAND_LONG": Fleet._command,
    "COMMAND_INT": Fleet._command,
    "SET_MODE": Fleet._legacy_set_mode,
    "PARAM_REQUEST_LIST": Fleet._param,
    "PARAM_REQUEST_READ": Fleet._param,
    "PARAM_SET": Fleet._param,
    "TIMESYNC": Fleet._timesync,
    "SET_ATTITUDE_TARGET": Fleet._attitude_target,
    "SET_POSITION_TARGET_LOCAL_NED": Fleet._position_target,
    "SET_ACTUATOR_CONTROL_TARGET": Fleet._actuator_target,
}

__all__ = ["FAILED", "Fleet", "FleetConfig"]
