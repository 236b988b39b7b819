"""benchmarks/compare.py reads back the tables the benchmarks print, whichever commit printed
them, and says which way each figure went."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import compare  # noqa: E402

SITL = """\
case                                           real-time factor  target
---------------------------------------------  ----------------  ---------------
7 vehicles, free-running                       {free}x              >= 10x
7 vehicles, lockstep at 50 Hz, minimal client  {lock}x
largest fleet in real time: {n} vehicles        1.02x             >= 100 vehicles
"""

FLY = """\
quadlink fly on core 0, sitl_mock on core 1 (2 cores)

case       autopilot  vehicles  ticks  median [ms]  p99 [ms]  lost  CPU per tick [us]  others on core [%]
---------  ---------  --------  -----  -----------  --------  ----  -----------------  ------------------
real time  ardupilot  7         4202   0.93         1.74      0     716                0
real time  px4        7         4217   {med}         3.97      0     809                2
real time  px4        50        23673  14.34        32.90     0     505                0

largest fleet held (p99 < 5 ms, 50 Hz, no vehicle lost): 7 vehicles (p99 3.97 ms)
"""


def _by_name(figures: dict[compare.Figure, float]) -> dict[tuple[str, str], tuple[float, bool]]:
    return {(f.row, f.column): (v, f.higher_is_better) for f, v in figures.items()}


def test_the_sitl_table_is_read_with_the_fleet_size_out_of_its_label() -> None:
    got = _by_name(compare.parse_table("sitl", SITL.format(free=9.9, lock=6.8, n=86)))
    assert got == {
        ("7 vehicles, free-running", "real-time factor"): (9.9, True),
        ("7 vehicles, lockstep at 50 Hz, minimal client", "real-time factor"): (6.8, True),
        ("largest fleet in real time", "vehicles"): (86.0, True),
    }


def test_the_fly_table_keys_rows_by_autopilot_and_size_and_skips_counts() -> None:
    got = _by_name(compare.parse_table("fly", FLY.format(med=2.10)))
    assert got[("real time, px4 autopilot, 50 vehicles", "p99 [ms]")] == (32.90, False)
    assert got[("real time, ardupilot autopilot, 7 vehicles", "CPU per tick [us]")] == (716.0, False)
    assert got[("real time, px4 autopilot, 7 vehicles", "median [ms]")] == (2.10, False)
    columns = {c for _, c in got}
    assert columns == {"median [ms]", "p99 [ms]", "CPU per tick [us]"}  # not ticks, lost, others


def test_the_comparison_says_better_and_worse_and_fails_on_worse(capsys: pytest.CaptureFixture[str]) -> None:
    runs = {
        "base": {
            f: [v] for f, v in compare.parse_table("sitl", SITL.format(free=10.0, lock=5.0, n=80)).items()
        },
        "head": {
            f: [v] for f, v in compare.parse_table("sitl", SITL.format(free=12.0, lock=4.0, n=81)).items()
        },
    }
    worse = compare.print_comparison(("base", "head"), runs)
    out = capsys.readouterr().out

    def row(case: str) -> list[str]:
        return next(line for line in out.splitlines() if f"  {case}  " in line).split()

    assert row("7 vehicles, free-running")[-2:] == ["1.20", "better"]
    assert row("7 vehicles, lockstep at 50 Hz, minimal client")[-2:] == ["0.80", "WORSE"]
    assert row("largest fleet in real time")[-2:] == ["1.01", "same"]
    assert worse == 1


def test_an_unknown_commit_is_one_line_and_exit_1() -> None:
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "compare.py"), "no-such-commit-xyz", "."],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 1
    assert done.stderr.strip() == f"compare: error: 'no-such-commit-xyz' is not a commit of {ROOT}"
