"""The one progress line (quadlink.report.progress): rewritten in place on a terminal, sparse
plain lines elsewhere (a CI log gets no carriage returns), nothing when quiet."""

from __future__ import annotations

import io

from quadlink.report.progress import ProgressLine
from quadlink.sim.runner import sim_progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _line(done: float, total: float, _elapsed: float) -> str:
    return f"  {done:.0f} / {total:.0f} done"


def test_elsewhere_a_plain_line_at_each_tenth() -> None:
    out = io.StringIO()
    with ProgressLine(_line, stream=out) as bar:
        for k in range(0, 101):
            bar.update(k, 100)
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    # nothing at 0 (the clock starts), then 1 %, 10 %, ..., 100 %
    assert lines == [_line(k, 100, 0) for k in (1, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100)]


def test_on_a_terminal_one_line_rewritten_and_ended() -> None:
    out = _Terminal()
    bar = ProgressLine(_line, stream=out, min_interval_s=0.0)
    bar.update(0, 1000)
    bar.update(999, 1000)
    bar.update(5, 1000)  # a shorter line wipes the rest of the longer one
    assert out.getvalue() == "\r  999 / 1000 done\r  5 / 1000 done  "
    bar.update(1000, 1000)  # done: the line is ended
    bar.update(1000, 1000)  # and not drawn again
    bar.close()
    assert out.getvalue().endswith("\r  1000 / 1000 done\n") and out.getvalue().count("\n") == 1


def test_close_ends_a_line_left_open() -> None:
    out = _Terminal()
    with ProgressLine(_line, stream=out, min_interval_s=0.0) as bar:
        bar.update(3, 10)  # an interrupted or diverged run stops short of the total
    bar.close()
    assert out.getvalue() == "\r  3 / 10 done\n"


def test_on_a_terminal_drawn_at_most_every_interval() -> None:
    out = _Terminal()
    bar = ProgressLine(_line, stream=out, min_interval_s=60.0)
    for k in range(1, 100):
        bar.update(k, 100)
    assert out.getvalue() == "\r  1 / 100 done"


def test_quiet_shows_nothing() -> None:
    for out in (io.StringIO(), _Terminal()):
        with ProgressLine(_line, stream=out, quiet=True) as bar:
            bar.update(50, 100)
            bar.update(100, 100)
        assert out.getvalue() == ""


def test_the_sims_line_reads_as_before() -> None:
    out = io.StringIO()
    bar = sim_progress(out)
    bar.update(0.0, 100.0)
    bar.update(10.0, 100.0)
    (line,) = out.getvalue().splitlines()
    assert line.startswith("  simulating    10.0 / 100.0 s   10.0 %") and line.endswith("x real time")
