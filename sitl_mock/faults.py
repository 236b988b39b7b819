"""Link faults on purpose: loss, delay, jitter, duplication, reordering, corruption, cuts;
and a vehicle (or a man in the middle) that says what is not so.

A ``FaultyPipe`` sits on one direction of one vehicle's link. Packets go in with the
simulated time they were sent and come out when simulated time reaches their release time,
so a delay is exact in simulated time however loaded the machine is. Seeded: the same spec
and seed give the same faults.

Spec (``--faults``, a scenario's ``faults`` or a flight config's ``sim.faults``), e.g.
``loss=0.1,delay=0.02,jitter=0.01,dup=0.01,reorder=0.05,corrupt=0.001,cut=30-35``;
``rekey=T`` switches a signing vehicle's key at time T (on the cut windows' clock) to another:
``up.`` it signs with it, ``down.`` it checks what it receives with it, both without a prefix;
prefix keys with ``up.`` (vehicle -> client) or ``down.`` (client -> vehicle) for one
direction, and select vehicles with ``@1,3:`` before the list (``@1:cut=10-15``).

What the vehicle says, on the vehicle -> client direction only (where the attack sat: a
``down.`` prefix is refused), at times T or windows T1-T2 of the same clock as the cuts
(simulated time from boot, or from the scenario's start), each key repeatable:

* ``nan=T`` / ``inf=T``: the first LOCAL_POSITION_NED at or after T (one sample) has every
  position and velocity field NaN / +inf.
* ``spike=T1-T2``: LOCAL_POSITION_NED's north position moved by ``spike_m`` (default 1e30 m)
  for the window; ``spike_m=50`` makes it a jump an estimator reset could be.
* ``clock_jump=T``: the first LOCAL_POSITION_NED at or after T stamped one hour ahead.
* ``reboot=T``: the autopilot reboots: silent for ``REBOOT_S``, then back with its clock from
  0, disarmed, its streams at their defaults and its sequence numbers from 0.
* ``dup_sysid=T1-T2``: a second talker with the vehicle's system and component id and its own
  sequence counter sends heartbeats that say disarmed, and its own telemetry (standing at its
  origin, on a clock a quarter second behind the vehicle's).
* ``spoof_heartbeat=T``: one forged HEARTBEAT from the vehicle's ids saying the autopilot's
  hold mode (PX4 AUTO.LOITER, ArduPilot LOITER), armed as the vehicle is.
* ``drift=PPM``: the vehicle's clock (time_boot_ms, TIMESYNC) runs PPM parts per million fast
  (negative: slow), as a real autopilot's crystal does (about 50 ppm).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

REBOOT_S = 2.0  # a reboot's silence: the autopilot booting (a real one takes seconds)
CLOCK_JUMP_MS = 3_600_000  # clock_jump: one hour ahead
SPIKE_M = 1e30  # spike's default offset: a float32 still holds it
DRIFT_MAX_PPM = 1e4  # 1 %: far beyond any crystal, for tests that want it visible
LINK_KEYS = ("loss", "delay", "jitter", "dup", "reorder", "corrupt", "cut")
# What the vehicle says, faked on its way up: never on the client -> vehicle direction.
VEHICLE_KEYS = (
    "nan",
    "inf",
    "spike",
    "spike_m",
    "clock_jump",
    "reboot",
    "dup_sysid",
    "spoof_heartbeat",
    "drift",
)
Window = tuple[float, float]


def since(t: float, origin: float) -> float:
    """Simulated time t on a clock started at ``origin`` [s], to the nanosecond: both are on
    the physics step's grid, and their difference in floats rounds by how large they are (a
    window's edge would fall on either side of a tick by how long the pre-flight took)."""
    return round(t - origin, 9)


@dataclass(frozen=True)
class Faults:
    loss: float = 0.0  # probability a packet is dropped
    delay: float = 0.0  # s, one way
    jitter: float = 0.0  # s, uniform +- around delay
    dup: float = 0.0  # probability a packet is sent twice
    reorder: float = 0.0  # probability a packet is held back one extra delay
    corrupt: float = 0.0  # probability one byte of a packet is flipped
    cuts: tuple[Window, ...] = ()  # [start, end) windows of simulated time
    rekey: float | None = None  # from this simulated time on, another signing key
    # What the vehicle says (up only), at times [s] or [start, end) windows of the cuts' clock
    nan: tuple[float, ...] = ()
    inf: tuple[float, ...] = ()
    spike: tuple[Window, ...] = ()
    spike_m: float = SPIKE_M
    clock_jump: tuple[float, ...] = ()
    reboot: tuple[float, ...] = ()
    dup_sysid: tuple[Window, ...] = ()
    spoof_heartbeat: tuple[float, ...] = ()
    drift: float = 0.0  # ppm

    @cached_property  # asked every tick of every vehicle: the spec does not change
    def active(self) -> bool:
        """Any fault of the link itself (the pipe's work; a rekey is done by the vehicle)."""
        link = {k: getattr(self, k) for k in ("loss", "delay", "jitter", "dup", "reorder", "corrupt", "cuts")}
        return any(bool(v) for v in link.values())

    @cached_property
    def tampers(self) -> bool:
        """Any fault of what the vehicle says (the telemetry's work)."""
        return any(bool(getattr(self, k)) for k in VEHICLE_KEYS if k not in ("spike_m",))

    def cut_at(self, t: float) -> bool:
        return any(a <= t < b for a, b in self.cuts)


NONE = Faults()


class FaultSpecError(ValueError):
    pass


def _window(key: str, value: str) -> Window:
    # the '-' between the two times, not one of an exponent (cut=1e-3-5)
    dashes = [i for i, c in enumerate(value) if c == "-" and i > 0 and value[i - 1] not in "eE"]
    if len(dashes) != 1:
        raise FaultSpecError(f"{key}={value}: expected start-end in seconds, e.g. {key}=5-7.5")
    a, b = float(value[: dashes[0]]), float(value[dashes[0] + 1 :])
    if not (math.isfinite(a) and a >= 0.0 and b > a):
        raise FaultSpecError(f"{key}={value}: expected start-end with 0 <= start < end")
    return a, b


def _time(key: str, value: str) -> float:
    t = float(value)
    if not (math.isfinite(t) and t >= 0.0):
        raise FaultSpecError(f"{key}={value}: expected a time in seconds >= 0")
    return t


def _apply(f: Faults, key: str, value: str) -> Faults:
    if key not in (*LINK_KEYS, "rekey", *VEHICLE_KEYS):
        known = ", ".join((*LINK_KEYS, "rekey", *VEHICLE_KEYS))
        raise FaultSpecError(f"unknown fault {key!r} (known: {known})")
    try:
        if key == "rekey":
            t = float(value)
            if not 0.0 <= t < 1e9:
                raise FaultSpecError(f"rekey={value}: expected a time >= 0 s")
            return replace(f, rekey=t)
        if key == "cut":
            return replace(f, cuts=(*f.cuts, _window(key, value)))
        if key in ("spike", "dup_sysid"):
            return replace(f, **{key: (*getattr(f, key), _window(key, value))})  # type: ignore[arg-type]
        if key in ("nan", "inf", "clock_jump", "reboot", "spoof_heartbeat"):
            return replace(f, **{key: (*getattr(f, key), _time(key, value))})  # type: ignore[arg-type]
        number = float(value)
    except ValueError as exc:
        if isinstance(exc, FaultSpecError):
            raise
        raise FaultSpecError(f"{key}={value}: expected a number ({exc})") from None
    if key in ("loss", "dup", "reorder", "corrupt"):
        if not 0.0 <= number <= 1.0:
            raise FaultSpecError(f"{key}={value}: expected a probability in [0, 1]")
    elif key in ("delay", "jitter"):
        if not 0.0 <= number <= 10.0:
            raise FaultSpecError(f"{key}={value}: expected seconds in [0, 10]")
    elif key == "spike_m":
        if not (math.isfinite(number) and 0.0 < abs(number) <= 1e38):
            raise FaultSpecError(f"{key}={value}: expected metres, non-zero, within a float32 (1e38)")
    elif key == "drift":
        if not (math.isfinite(number) and abs(number) <= DRIFT_MAX_PPM):
            raise FaultSpecError(f"{key}={value}: expected parts per million within +-{DRIFT_MAX_PPM:g}")
    else:
        known = ", ".join((*LINK_KEYS, "rekey", *VEHICLE_KEYS))
        raise FaultSpecError(f"unknown fault {key!r} (known: {known})")
    return replace(f, **{key: number})  # type: ignore[arg-type]


def parse_spec(spec: str, n_vehicles: int) -> list[tuple[Faults, Faults]]:
    """(up, down) faults per vehicle from a spec string; ';' separates groups."""
    out = [(NONE, NONE) for _ in range(n_vehicles)]
    for group in filter(None, (g.strip() for g in spec.split(";"))):
        targets: list[int] = list(range(n_vehicles))
        if group.startswith("@"):
            head, colon, group = group[1:].partition(":")
            if not colon or not group.strip():
                raise FaultSpecError(f"@{head}: expected @vehicles:faults, e.g. @0,2:loss=0.2")
            try:
                targets = [int(x) for x in head.split(",")]
            except ValueError:
                raise FaultSpecError(f"@{head}: expected vehicle indices like @0,2") from None
            if any(not 0 <= i < n_vehicles for i in targets):
                raise FaultSpecError(f"@{head}: vehicles are numbered 0..{n_vehicles - 1}")
        for item in filter(None, (x.strip() for x in group.split(","))):
            key, sep, value = item.partition("=")
            if not sep:
                raise FaultSpecError(f"{item!r}: expected key=value")
            direction, _, name = key.rpartition(".")
            if direction not in ("", "up", "down"):
                raise FaultSpecError(f"{key}: direction must be up. or down.")
            vehicle_says = name in VEHICLE_KEYS
            if vehicle_says and direction == "down":
                raise FaultSpecError(
                    f"{key}: what the vehicle says is faked on the vehicle -> client direction only (up.)"
                )
            for i in targets:
                up, down = out[i]
                if direction in ("", "up"):
                    up = _apply(up, name, value)
                if direction in ("", "down") and not vehicle_says:
                    down = _apply(down, name, value)
                out[i] = (up, down)
    return out


@dataclass
class Tamper:
    """One vehicle's faked sayings: which timed faults are due, each once (seeded: nothing
    here is random, the times are the spec's)."""

    faults: Faults
    fired: set[tuple[str, float]] = field(default_factory=set)

    def due(self, kind: str, ts: float | None) -> bool:
        """A one-shot fault of ``kind`` (nan, inf, clock_jump, reboot, spoof_heartbeat) whose
        time has come at scenario time ts, not yet fired: fired now."""
        if ts is None:
            return False
        for t in getattr(self.faults, kind):
            if ts >= t - 1e-9 and (kind, t) not in self.fired:
                self.fired.add((kind, t))
                return True
        return False

    def within(self, kind: str, ts: float | None) -> bool:
        """Inside one of the windows of ``kind`` (spike, dup_sysid) at scenario time ts."""
        # (to a nanosecond: ts is a difference of two simulated times, off the grid by rounding)
        return ts is not None and any(a - 1e-9 <= ts < b - 1e-9 for a, b in getattr(self.faults, kind))


@dataclass
class FaultyPipe:
    """One direction of one link. ``push`` at send time, ``pop_due`` at delivery time."""

    faults: Faults
    rng: np.random.Generator
    _heap: list[tuple[float, int, bytes]] = field(default_factory=list)
    _seq: int = 0
    dropped: int = 0
    corrupted: int = 0
    # Where cut windows count from: 0 (boot), a scenario's start, or None (not started: no
    # cuts yet). The fleet moves it with its disturbances' clock.
    cut_origin: float | None = 0.0

    def rekeyed_at(self, t: float) -> bool:
        """A ``rekey`` fault's time has come (on the cut windows' clock)."""
        r = self.faults.rekey
        return r is not None and self.cut_origin is not None and since(t, self.cut_origin) >= r

    def push(self, t: float, data: bytes) -> None:
        f = self.faults
        if not f.active:
            self._put(t, data)
            return
        cut = self.cut_origin is not None and f.cut_at(since(t, self.cut_origin))
        if cut or self.rng.random() < f.loss:
            self.dropped += 1
            return
        copies = 2 if self.rng.random() < f.dup else 1
        for _ in range(copies):
            delay = f.delay + (self.rng.uniform(-f.jitter, f.jitter) if f.jitter else 0.0)
            if self.rng.random() < f.reorder:
                delay += max(f.delay, 0.005)
            payload = data
            if self.rng.random() < f.corrupt and data:
                b = bytearray(data)
                b[int(self.rng.integers(len(b)))] ^= 1 << int(self.rng.integers(8))
                payload = bytes(b)
                self.corrupted += 1
            self._put(t + max(0.0, delay), payload)

    def _put(self, release: float, data: bytes) -> None:
        heapq.heappush(self._heap, (release, self._seq, data))
        self._seq += 1

    def pop_due(self, t: float) -> list[bytes]:
        out = []
        while self._heap and self._heap[0][0] <= t + 1e-12:
            out.append(heapq.heappop(self._heap)[2])
        return out

    def clear(self) -> None:
        """Forget what is queued (a vehicle that rebooted never sends it)."""
        self._heap.clear()

    def next_release(self) -> float | None:
        return self._heap[0][0] if self._heap else None
