"""Link faults on purpose: loss, delay, jitter, duplication, reordering, corruption, cuts.

A ``FaultyPipe`` sits on one direction of one vehicle's link. Packets go in with the
simulated time they were sent and come out when simulated time reaches their release time,
so a delay is exact in simulated time however loaded the machine is. Seeded: the same spec
and seed give the same faults.

Spec (``--faults`` or a scenario's ``faults``), e.g.
``loss=0.1,delay=0.02,jitter=0.01,dup=0.01,reorder=0.05,corrupt=0.001,cut=30-35``;
``rekey=T`` switches a signing vehicle's key at time T (on the cut windows' clock) to another:
``up.`` it signs with it, ``down.`` it checks what it receives with it, both without a prefix;
prefix keys with ``up.`` (vehicle -> client) or ``down.`` (client -> vehicle) for one
direction, and select vehicles with ``@1,3:`` before the list (``@1:cut=10-15``).
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field, replace

import numpy as np


@dataclass(frozen=True)
class Faults:
    loss: float = 0.0  # probability a packet is dropped
    delay: float = 0.0  # s, one way
    jitter: float = 0.0  # s, uniform +- around delay
    dup: float = 0.0  # probability a packet is sent twice
    reorder: float = 0.0  # probability a packet is held back one extra delay
    corrupt: float = 0.0  # probability one byte of a packet is flipped
    cuts: tuple[tuple[float, float], ...] = ()  # [start, end) windows of simulated time
    rekey: float | None = None  # from this simulated time on, another signing key

    @property
    def active(self) -> bool:
        """Anything done to the packets themselves (a rekey is done by the vehicle)."""
        return replace(self, rekey=None) != Faults()

    def cut_at(self, t: float) -> bool:
        return any(a <= t < b for a, b in self.cuts)


NONE = Faults()


class FaultSpecError(ValueError):
    pass


def _apply(f: Faults, key: str, value: str) -> Faults:
    try:
        if key == "rekey":
            t = float(value)
            if not 0.0 <= t < 1e9:
                raise FaultSpecError(f"rekey={value}: expected a time >= 0 s")
            return replace(f, rekey=t)
        if key == "cut":
            a, b = (float(x) for x in value.split("-", 1))
            if not b > a:
                raise FaultSpecError(f"cut={value}: expected start-end with end > start")
            return replace(f, cuts=(*f.cuts, (a, b)))
        number = float(value)
    except ValueError as exc:
        raise FaultSpecError(f"{key}={value}: expected a number ({exc})") from None
    if key in ("loss", "dup", "reorder", "corrupt"):
        if not 0.0 <= number <= 1.0:
            raise FaultSpecError(f"{key}={value}: expected a probability in [0, 1]")
    elif key in ("delay", "jitter"):
        if not 0.0 <= number <= 10.0:
            raise FaultSpecError(f"{key}={value}: expected seconds in [0, 10]")
    else:
        raise FaultSpecError(
            f"unknown fault {key!r} (known: loss, delay, jitter, dup, reorder, corrupt, cut, rekey)"
        )
    return replace(f, **{key: number})  # type: ignore[arg-type]


def parse_spec(spec: str, n_vehicles: int) -> list[tuple[Faults, Faults]]:
    """(up, down) faults per vehicle from a spec string; ';' separates groups."""
    out = [(NONE, NONE) for _ in range(n_vehicles)]
    for group in filter(None, (g.strip() for g in spec.split(";"))):
        targets: list[int] = list(range(n_vehicles))
        if group.startswith("@"):
            head, _, group = group[1:].partition(":")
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
            for i in targets:
                up, down = out[i]
                if direction in ("", "up"):
                    up = _apply(up, name, value)
                if direction in ("", "down"):
                    down = _apply(down, name, value)
                out[i] = (up, down)
    return out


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
        return r is not None and self.cut_origin is not None and t - self.cut_origin >= r

    def push(self, t: float, data: bytes) -> None:
        f = self.faults
        if not f.active:
            self._put(t, data)
            return
        cut = self.cut_origin is not None and f.cut_at(t - self.cut_origin)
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

    def next_release(self) -> float | None:
        return self._heap[0][0] if self._heap else None
