"""The live status view: one line per vehicle, redrawn a few times a second on a terminal
(a line of progress every few seconds when the output is a file or a pipe)."""

from __future__ import annotations

import math
import sys
import time
from typing import TYPE_CHECKING, TextIO

import numpy as np

if TYPE_CHECKING:
    from .run import Flight

PLAIN_EVERY_S = 5.0


class StatusView:
    def __init__(self, flight: Flight, hz: float, out: TextIO | None = None) -> None:
        self.flight = flight
        self.out = out or sys.stderr
        self.period = 1.0 / hz if hz > 0 else math.inf
        self.tty = self.out.isatty()
        self._next = 0.0
        self._lines = 0

    def note(self, text: str) -> None:
        """An event: printed above the view, kept in the scroll-back."""
        self._erase()
        print(text, file=self.out, flush=True)

    def maybe_draw(self) -> None:
        now = time.monotonic()
        if now < self._next or self.flight.phase != "mission":
            return
        self._next = now + (self.period if self.tty else max(self.period, PLAIN_EVERY_S))
        lines = self.render()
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

    def render(self) -> list[str]:
        f = self.flight
        now = f._mission_now()
        dur = f.s.duration_s
        progress = "" if now is None else f"t = {now:6.1f} / {dur:g} s ({100 * min(1.0, now / dur):3.0f} %)"
        head = f"mission {progress}"
        rows = [
            head,
            f"  {'vehicle':10} {'mode':12} {'armed':5} {'state':9} {'age ms':>6} {'|e| m':>7} "
            f"{'thrust':>6} {'clamps':>6}",
        ]
        for v in f.vehicles:
            s = v.session
            age = "-" if now is None or v.kin is None else f"{1000 * max(0.0, now - v.kin.t):.0f}"
            e = f.tracks[v.index].last_err
            err = f"{float(np.linalg.norm(e)):.3f}" if e is not None else "-"
            rows.append(
                f"  {v.name:10} {s.mode_name:12} {'yes' if s.armed else 'no':5} {v.state:9} {age:>6} "
                f"{err:>7} "
                f"{v.last_thrust_norm:6.3f} {v.clamps:6d}"
            )
        return rows
