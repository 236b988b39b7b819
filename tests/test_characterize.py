"""``quadlink characterize`` end to end: the real command in a subprocess against a real
``python -m sitl_mock`` process (PX4 over UDP, ArduPilot over TCP), at 4x real time.

Nothing here waits on a wall-clock window: each test waits on what the command reports (its
progress lines, its exit) and reads what happened from its tlog, in the vehicle's own time.
The wall-clock timeouts only stop a hung process.
"""

from __future__ import annotations

import itertools
import math
import os
import re
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from quadlink.control.response import fopdt_response
from quadlink.fly.steptest import (
    HeightHold,
    Options,
    Samples,
    StepRecord,
    analyse,
    drift_m,
    plan,
    safety_problem,
    table_lines,
    yaml_snippet,
)
from tests.flyhelp import read_tlog

ROOT = Path(__file__).resolve().parents[1]
# Free-running: a stall of a loaded machine becomes vehicle time in the measured dead time
# (4x read PX4's 83 ms as 123 ms once). ArduPilot at 4x: its estimate takes 38 s of vehicle
# time, past what characterize waits for it at 2x.
SPEEDUP = {"px4": 2.0, "ardupilot": 4.0}
HANG_S = 180.0  # only against a hung process


# ---------------------------------------------------------------------- expected figures
@dataclass(frozen=True)
class Expected:
    """Bounds every step's figure must fall in (the table's whole min-max range)."""

    dead_ms: tuple[float, float]
    rise_s: tuple[float, float]
    overshoot_pct: tuple[float, float]
    within_s: tuple[float, float]
    model_dead_s: tuple[float, float]  # the FOPDT fit written to --out
    model_tau_s: tuple[float, float]


# sitl_mock's paper attitude RISE at 2 kHz (DESIGN.md s6, "sitl_mock today": 20-32 ms, 0.05 s,
# 16 %, 0.17 s). Measured here from the moment the changed setpoint leaves: 11-25 ms, 0.050 s,
# 16-17 %, 0.16-0.17 s; its FOPDT fit 33-35 ms behind 0.018-0.020 s (a least-squares FOPDT
# puts an overshooting response's dead time late). Bounds: within 2x of the README's 13-22 ms,
# 0.05 s, 16 % and 0.17 s (the fit is not a README figure). The dead time reads a few ms early
# at most: the setpoint takes effect on the simulator's next 4 ms tick, and the 5 % crossing is
# interpolated between 100 Hz samples on the response's quadratic start.
COMPANION = Expected((6.5, 44), (0.025, 0.10), (8, 30), (0.085, 0.34), (0.01, 0.08), (0.005, 0.06))
# The real autopilots' rows (DESIGN.md s6) within +-25 % on dead time, rise and settling, and
# overshoot at most 5 %: what sitl_mock's default attitude path must answer like.
REAL_ARDUPILOT = Expected((45, 100), (0.225, 0.40), (0, 5), (0.28, 0.51), (0.03, 0.12), (0.09, 0.2))
REAL_PX4 = Expected((60, 120), (0.22, 0.425), (0, 5), (0.30, 0.58), (0.04, 0.14), (0.09, 0.2))
# (personality, sitl_mock's --attitude, what it must measure)
CASES = [
    ("px4", "autopilot", REAL_PX4),
    ("ardupilot", "autopilot", REAL_ARDUPILOT),
    ("px4", "companion", COMPANION),
]


def _attitude_args(attitude: str) -> list[str]:
    return ["--attitude", attitude]


# ---------------------------------------------------------------------- processes
@dataclass
class Sim:
    proc: subprocess.Popen[str]
    personality: str
    base: int

    @property
    def url(self) -> str:
        if self.personality == "ardupilot":
            return f"tcp:127.0.0.1:{self.base}"
        return f"udpin:127.0.0.1:{self.base}"  # the vehicle sends to P + 0, listens on P + 40


def _start_sim(personality: str, attitude: str = "companion") -> Sim:
    cmd = [sys.executable, "-m", "sitl_mock", "--personality", personality, "--base-port", "auto"]
    cmd += ["--speedup", str(SPEEDUP[personality]), *_attitude_args(attitude)]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    base = None
    for _ in range(20):
        line = p.stdout.readline()  # type: ignore[union-attr]
        if line.startswith("sitl-mock: base port"):
            base = int(line.split()[-1])
        if not line or "sitl-mock: ready" in line:
            break
    if base is None:
        p.kill()
        raise RuntimeError(f"sitl-mock ({personality}) did not start: {p.communicate()[0]}")
    return Sim(p, personality, base)


@pytest.fixture
def sim(request: pytest.FixtureRequest) -> Iterator[Sim]:
    personality, attitude = getattr(request, "param", ("px4", "companion"))
    s = _start_sim(personality, attitude)
    try:
        yield s
    finally:
        s.proc.send_signal(signal.SIGTERM)
        try:
            s.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            s.proc.kill()
            s.proc.communicate()


def _characterize(*args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "quadlink", "characterize", *args]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=HANG_S)


def _vehicle(msgs: list[Any], kind: str) -> list[Any]:
    return [m for m in msgs if m.get_type() == kind and m.get_srcSystem() == 1 and m.get_srcComponent() == 1]


def _texts(msgs: list[Any]) -> list[str]:
    return [m.text for m in _vehicle(msgs, "STATUSTEXT")]


def _commands(msgs: list[Any]) -> list[int]:
    return [m.command for m in msgs if m.get_type() == "COMMAND_LONG" and m.get_srcSystem() == 255]


def _landed_at_the_end(msgs: list[Any]) -> None:
    assert 21 in _commands(msgs)  # MAV_CMD_NAV_LAND
    assert "Landing detected: disarmed" in _texts(msgs)
    assert not _vehicle(msgs, "HEARTBEAT")[-1].base_mode & 128  # its last word: disarmed


_RANGE = re.compile(r"(-?[\d.]+)(?:-([\d.]+))? (ms|s|%)")


def _table(stdout: str) -> dict[str, dict[str, Any]]:
    """The printed table: per axis, its steps and each figure's (lo, hi)."""
    out: dict[str, dict[str, Any]] = {}
    for line in stdout.splitlines():
        cells = re.split(r"\s{2,}", line.strip())
        if len(cells) == 6 and cells[0] in ("roll", "pitch"):
            figures = []
            for cell in cells[2:]:
                m = _RANGE.fullmatch(cell)
                assert m is not None, line
                lo = float(m.group(1))
                figures.append((lo, float(m.group(2)) if m.group(2) else lo))
            out[cells[0]] = {"steps": cells[1], "figures": figures}
    return out


# ---------------------------------------------------------------------- the command, flown
@pytest.mark.parametrize(
    ("sim", "expected"),
    [((p, a), e) for p, a, e in CASES],
    indirect=["sim"],
    ids=[f"{p}-{a}" for p, a, _ in CASES],
)
def test_takes_off_measures_both_axes_and_lands(sim: Sim, expected: Expected, tmp_path: Path) -> None:
    out, tlog = tmp_path / "attitude.yaml", tmp_path / "run.tlog"
    r = _characterize("--url", sim.url, "--takeoff", "3", "--out", str(out), "--tlog", str(tlog))
    assert r.returncode == 0, r.stderr[-3000:]
    table = _table(r.stdout)
    assert set(table) == {"roll", "pitch"}, r.stdout
    bounds = [expected.dead_ms, expected.rise_s, expected.overshoot_pct, expected.within_s]
    for axis, row in table.items():
        assert row["steps"] == "8/8", (axis, r.stdout)
        for (lo, hi), (low, high), name in zip(
            row["figures"], bounds, ("dead", "rise", "over", "within"), strict=True
        ):
            assert low <= lo <= hi <= high, (axis, name, lo, hi, r.stdout)
    # the snippet the flight config reads, with the table, the vehicle and the date beside it
    text = out.read_text()
    doc = yaml.safe_load(text)
    assert doc["attitude"]["loop"] == "autopilot"
    model = doc["attitude"]["model"]
    assert expected.model_dead_s[0] <= model["dead_time_s"] <= expected.model_dead_s[1], text
    assert expected.model_tau_s[0] <= model["time_constant_s"] <= expected.model_tau_s[1], text
    assert f"{sim.personality} system 1 ({sim.url})" in text and re.search(r"20\d\d-\d\d-\d\d", text)
    assert "#   " + _table_line(r.stdout, "roll") in text
    # what went over the link: a take-off, setpoints at 50 Hz and ATTITUDE at 100 Hz in the
    # vehicle's time, and a landing that ends disarmed
    msgs = read_tlog(tlog)
    assert 22 in _commands(msgs)  # MAV_CMD_NAV_TAKEOFF
    stamps = np.array([m.time_boot_ms for m in msgs if m.get_type() == "SET_ATTITUDE_TARGET"])
    # one setpoint per 20 ms of ATTITUDE; at 4x on a busy machine a few ATTITUDE arrive together
    # and share one setpoint: intervals stretch (a loaded run had a median of 28 ms), never shrink
    rate_hz = (stamps.size - 1) / (np.ptp(stamps) / 1000.0)
    assert 20 <= np.median(np.diff(stamps)) <= 28 and 30.0 < rate_hz <= 51.0
    att = np.array([m.time_boot_ms for m in _vehicle(msgs, "ATTITUDE")])
    att = att[(att > stamps.min()) & (att < stamps.max())]
    assert 90.0 < (att.size - 1) / (np.ptp(att) / 1000.0) < 110.0
    _landed_at_the_end(msgs)
    if sim.personality == "ardupilot":
        sets = [m for m in msgs if m.get_type() == "PARAM_SET" and m.param_id.startswith("GUID_OPTIONS")]
        assert sets and int(sets[-1].param_value) & 8
        assert "warning: hover throttle from MOT_THST_HOVER (0.390)" in r.stderr


def _table_line(stdout: str, axis: str) -> str:
    return next(line.strip() for line in stdout.splitlines() if line.strip().startswith(axis + " "))


def test_refuses_a_vehicle_on_the_ground_without_takeoff(sim: Sim, tmp_path: Path) -> None:
    tlog = tmp_path / "run.tlog"
    r = _characterize("--url", sim.url, "--tlog", str(tlog))
    assert r.returncode == 1, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith(f"quadlink: error: px4 system 1 ({sim.url}): disarmed: refusing"), r.stderr
    assert "--takeoff ALT_M" in last and "Traceback" not in r.stderr
    assert not {400, 22, 176} & set(_commands(read_tlog(tlog)))  # nothing armed, nothing switched


def test_an_angle_over_20_degrees_is_refused_before_connecting() -> None:
    r = _characterize("--url", "udpin:127.0.0.1:9", "--angle-deg", "30")
    assert r.returncode == 2
    assert r.stderr.strip() == (
        "quadlink: error: --angle-deg: expected a step of more than 0 and at most 20 degrees, got 30"
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--axes", "yaw"], "--axes: expected roll, pitch or roll,pitch, got 'yaw'"),
        (["--steps", "0"], "--steps: expected 1 to 10 cycles per axis, got 0"),
        (["--hold-s", "0.1"], "--hold-s: expected 0.5 to 5 seconds, got 0.1"),
        (["--takeoff", "0.2"], "--takeoff: expected a height of 1 to 30 m above the ground, got 0.2"),
        (["--hover-throttle", "1.5"], "--hover-throttle: expected a normalized thrust 0.05-0.95, got 1.5"),
        (
            ["--out", "/nonexistent/x.yaml"],
            "--out /nonexistent/x.yaml: expected a file in an existing folder",
        ),
    ],
)
def test_other_options_are_checked_before_connecting(
    args: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from quadlink.cli import main

    assert main(["characterize", "--url", "udpin:127.0.0.1:9", *args]) == 2
    assert capsys.readouterr().err.strip() == f"quadlink: error: {message}"


def test_ctrl_c_during_the_steps_lands_the_vehicle(sim: Sim, tmp_path: Path) -> None:
    tlog = tmp_path / "run.tlog"
    cmd = [sys.executable, "-m", "quadlink", "characterize", "--url", sim.url, "--takeoff", "3"]
    p = subprocess.Popen(
        [*cmd, "--tlog", str(tlog)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    watchdog = threading.Timer(HANG_S, p.kill)
    watchdog.start()
    seen = []
    try:
        for line in p.stderr:  # type: ignore[union-attr]
            seen.append(line)
            if "roll cycle 1/2: -10 deg" in line:  # two steps flown, the third just sent
                p.send_signal(signal.SIGINT)
        stdout, _ = p.communicate()
    finally:
        watchdog.cancel()
        if p.poll() is None:
            p.kill()
    stderr = "".join(seen)
    assert p.returncode == 130, stderr[-3000:]
    assert "interrupted: landing" in stderr and "landed and disarmed" in stderr
    assert "Traceback" not in stderr
    assert _table(stdout)["roll"]["steps"] == "2/3"  # what was flown is still measured
    _landed_at_the_end(read_tlog(tlog))


def test_the_watch_stops_a_sinking_vehicle_and_lands_it(sim: Sim, tmp_path: Path) -> None:
    """A hover throttle far too low (0.4 where it hovers at 0.5): the height hold's trim is
    bounded to 20 %, the vehicle sinks, and the watch stops the test at 1.5 m."""
    tlog = tmp_path / "run.tlog"
    r = _characterize("--url", sim.url, "--takeoff", "4", "--hover-throttle", "0.4", "--tlog", str(tlog))
    assert r.returncode == 1, r.stderr[-3000:]
    last = r.stderr.strip().splitlines()[-1]
    assert re.fullmatch(
        rf"quadlink: error: px4 system 1 \({re.escape(sim.url)}\): safety stop: sank 1\.5\d m below where "
        r"the test began \(limit 1\.5 m\): levelled, landed",
        last,
    ), r.stderr
    msgs = read_tlog(tlog)
    _landed_at_the_end(msgs)
    assert not any("Crash" in t for t in _texts(msgs))


# ---------------------------------------------------------------------- the pure parts
def test_the_plan_alternates_the_cycles_so_that_the_drift_cancels() -> None:
    opts = Options("udpin:127.0.0.1:9", angle_rad=math.radians(10), steps=2, hold_s=1.0)
    segs = plan(opts)
    assert len(segs) == 1 + 2 * 2 * 4 and segs[0].axis is None
    roll = [round(math.degrees(s.target_rad)) for s in segs if s.axis == "roll"]
    assert roll == [10, 0, -10, 0, -10, 0, 10, 0]
    assert all(b.start_s == a.end_s for a, b in itertools.pairwise(segs))
    assert segs[-1].end_s == pytest.approx(17.0)
    assert [s.before_rad for s in segs[1:4]] == [0.0, segs[1].target_rad, 0.0]
    assert drift_m(opts) == pytest.approx(9.81 * math.tan(math.radians(10)) * 2.0)


def test_the_height_hold_divides_by_cos_tilt_and_trims_at_most_20_percent() -> None:
    h = HeightHold(hover=0.5, z_ref_m=3.0)
    assert h.thrust(0.02, 3.0, 0.0, 1.0) == pytest.approx(0.5)
    assert h.thrust(0.02, None, None, math.cos(math.radians(10))) == pytest.approx(
        0.5 / math.cos(math.radians(10))
    )
    assert h.thrust(0.02, 3.0 - 50.0, 0.0, 1.0) == pytest.approx(0.6)  # far below: +20 %, no more
    assert HeightHold(0.5, 3.0).thrust(0.02, 3.5, 1.0, 1.0) < 0.5  # above and climbing: less


def test_the_watch_names_what_went_wrong() -> None:
    a = math.radians(10)
    assert safety_problem(np.radians([19.0, -3.0, 1.0]), a, 3.0, 3.0) == ""
    assert safety_problem(np.radians([0.0, -20.5, 1.0]), a, 3.0, 3.0) == (
        "pitch -20.5 deg is more than 10 deg past the 10 deg step"
    )
    assert safety_problem(np.zeros(3), a, 1.4, 3.0) == "sank 1.60 m below where the test began (limit 1.5 m)"


def test_analyse_measures_a_recorded_fopdt_and_writes_a_snippet() -> None:
    """The analysis on a record as the loop makes it: 100 Hz with jitter, the steps' times."""
    opts = Options("udpin:127.0.0.1:9", steps=1, axes=("roll",), hold_s=1.0)
    segs = plan(opts)
    t0 = 20.0
    steps = [StepRecord(s, t0 + s.start_s + 0.003) for s in segs[1:]]
    rng = np.random.default_rng(0)
    t = t0 + np.arange(0.0, segs[-1].end_s, 0.01) + rng.uniform(-0.002, 0.002, int(segs[-1].end_s * 100))
    t_u = np.array([t0, *(s.t_step_s for s in steps)])
    u = np.array([0.0, *(s.segment.target_rad for s in steps)])
    roll = fopdt_response(t, t_u, u, 0.07, 0.14, 1.0)
    samples = Samples(list(t), list(roll), list(np.zeros_like(t)))
    (res,) = analyse(samples, steps, float(t[-1]))
    assert res.axis == "roll" and len(res.metrics) == 4
    assert res.fit is not None
    assert res.fit.dead_time_s == pytest.approx(0.07, abs=1e-3)
    assert res.fit.time_constant_s == pytest.approx(0.14, rel=0.02)
    row = _table("\n".join(table_lines([res])))["roll"]
    assert row["steps"] == "4/4"
    (dead_lo, dead_hi), _, (over_lo, over_hi), _ = row["figures"]
    t5_ms = (0.07 + 0.14 * math.log(1 / 0.95)) * 1e3
    assert t5_ms - 2 <= dead_lo <= dead_hi <= t5_ms + 2 and over_lo == over_hi == 0
    doc = yaml.safe_load(yaml_snippet([res], "px4 system 1 (udpin:127.0.0.1:9)", opts, "2026-12-17"))
    assert doc == {"attitude": {"loop": "autopilot", "model": {"dead_time_s": 0.07, "time_constant_s": 0.14}}}
