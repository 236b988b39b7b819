"""The progress line of a long command (``quadlink sim``'s run, ``quadlink replay``'s what-if and
playback): one facility, so that every command shows progress the same way.

On a terminal it is one line on stderr, rewritten in place (at most ``min_interval_s`` apart, and
always when the work is done) and ended by ``close()``. Anywhere else (a file, a pipe, a CI log)
it is a plain line at each tenth of the way, never a carriage return. ``quiet`` shows nothing.

The caller says what a line reads: ``line(done, total, elapsed_s)``, where ``elapsed_s`` runs
from the first update (a command's set-up, such as loading compiled kernels, is not counted).
An update with nothing done yet only starts that clock.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from types import TracebackType
from typing import TextIO

LineFormat = Callable[[float, float, float], str]  # (done, total, elapsed_s) -> the line


class ProgressLine:
    """``update(done, total)`` as the work goes, ``close()`` at the end (or use ``with``)."""

    def __init__(
        self,
        line: LineFormat,
        *,
        stream: TextIO | None = None,
        quiet: bool = False,
        steps: int = 10,
        min_interval_s: float = 0.1,
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.quiet = quiet
        self.tty = not quiet and _isatty(self.stream)
        self._line = line
        self._steps = max(1, steps)
        self._min_interval_s = min_interval_s
        self._start: float | None = None
        self._last_drawn = -math.inf
        self._step_shown = -1  # elsewhere than a terminal: the last tenth given a line
        self._open = False  # on a terminal: a line is drawn and not yet ended
        self._finished = False  # on a terminal: the last line is drawn and ended
        self._width = 0

    def update(self, done: float, total: float) -> None:
        if self.quiet:
            return
        now = time.perf_counter()
        if self._start is None:
            self._start = now
            if done <= 0:
                return
        fraction = min(max(done / total, 0.0), 1.0) if total > 0 else 1.0
        finished = fraction >= 1.0
        if self.tty:
            if self._finished or (not finished and now - self._last_drawn < self._min_interval_s):
                return
            text = self._line(done, total, now - self._start)
            pad = " " * max(0, self._width - len(text))  # the rest of a longer line before it
            self._width = len(text)
            self.stream.write("\r" + text + pad)
            self._open = True
            self._last_drawn = now
            if finished:
                self._finished = True
                self.close()
        else:
            step = int(fraction * self._steps)
            if step <= self._step_shown:
                return
            self._step_shown = step
            self.stream.write(self._line(done, total, now - self._start) + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End the terminal's line, if one is drawn (safe to call more than once)."""
        if self._open:
            self.stream.write("\n")
            self.stream.flush()
            self._open = False
            self._width = 0

    def __enter__(self) -> ProgressLine:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _isatty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False
