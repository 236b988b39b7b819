"""The live status view: one line per vehicle, redrawn a few times a second on a terminal
(a line of progress every few seconds when the output is a file or a pipe).

It draws a ``Snapshot`` the flight hands it at each refresh (``maybe_draw``): it never reads
the flight itself."""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TextIO

PLAIN_EVERY_S = 5.0


@dataclass(frozen=True)
class Row:
    """One vehicle, as the view shows it."""

    name: str
    mode: str
    armed: bool
    state: str
    kin_t: float | None  # mission time of its newest tick (None: none yet)
    error_m: float | None  # |error| of its newest tick (None: none)
    thrust: float  # the normalized thrust last sent
    clamps: int


@dataclass(frozen=True)
class Snapshot:
    """The flight at one refresh: mission time now (None before it), its length, the rows."""

    now: float | None
    duration_s: float
    rows: list[Row]


class StatusView:
    def __init__(self, hz: float, out: TextIO | None = None) -> None:
        self.out = out or sys.stderr
        self.period = 1.0 / hz if hz > 0 else math.inf
        self.tty = self.out.isatty()
        self._next = 0.0
        self._lines = 0

    def note(self, text: str) -> None:
        """An event: printed above the view, kept in the scroll-back."""
        self._erase()
        print(text, file=self.out, flush=True)

    def maybe_draw(self, phase: str, snapshot: Callable[[], Snapshot]) -> None:
        """Redraw if it is time and the mission runs; snapshot() is taken only then."""
        now = time.monotonic()
        if now < self._next or phase != "mission":
            return
        self._next = now + (self.period if self.tty else max(self.period, PLAIN_EVERY_S))
        lines = self.render(snapshot())
        if self.tty:
            self._erase()
            self.out.write("\n".join(lines) + "\n")
            self._lines = len(lines)
        else:
            self.out.write(lines[0] + "\n")
        self.out.flush()

    def _erase(self) -> None:
        if self.tty and self._lines:
            self.out.write(f"\x1b[{self._lines}F\x1b[J")
            self._lines = 0

    def close(self) -> None:
        self._erase()

    def render(self, snap: Snapshot) -> list[str]:
        now = snap.now
        dur = snap.duration_s
        progress = "" if now is None else f"t = {now:6.1f} / {dur:g} s ({100 * min(1.0, now / dur):3.0f} %)"
        head = f"mission {progress}"
        rows = [
            head,
            f"  {'vehicle':10} {'mode':12} {'armed':5} {'state':9} {'age ms':>6} {'|e| m':>7} "
            f"{'thrust':>6} {'clamps':>6}",
        ]
        for v in snap.rows:
            age = "-" if now is None or v.kin_t is None else f"{1000 * max(0.0, now - v.kin_t):.0f}"
            err = f"{v.error_m:.3f}" if v.error_m is not None else "-"
            rows.append(
                f"  {v.name:10} {v.mode:12} {'yes' if v.armed else 'no':5} {v.state:9} {age:>6} "
                f"{err:>7} "
                f"{v.thrust:6.3f} {v.clamps:6d}"
            )
        return rows
