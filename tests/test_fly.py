"""``quadlink fly`` end to end: the shipped formation over real MAVLink (UDP/TCP on loopback,
pymavlink on both ends) against the embedded sitl_mock fleet in lockstep.

The full-length flights are the issue's acceptance figures; each takes 20-30 s of wall time.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from tests.flyhelp import (
    ROOT,
    TlogTail,
    child_pid,
    fly,
    formation_config,
    pulse_peaks,
    read_tlog,
    tick_records,
)


def _assert_paper_figures(doc: dict) -> None:
    """README, "The shipped flight configs": leader steady 0.02-0.03 mm, 0.16 m after the 2 N
    step; followers 94-98 mm after each gust, settled in 0.72-0.78 s (bounds: within 2x)."""
    leader = doc["vehicles"]["leader"]
    assert len(pulse_peaks(doc, 10.0)) == len(pulse_peaks(doc, 60.0)) == 6
    assert max(leader["steady_mean_abs_m"]) <= 6e-5, leader["steady_mean_abs_m"]
    step = next(e for e in leader["events"] if e["t_s"] == 50.0)
    assert 0.08 <= step["peak_norm_m"] <= 0.2, step
    for name, (peak, settle) in {**pulse_peaks(doc, 10.0), **pulse_peaks(doc, 60.0)}.items():
        assert 0.047 <= peak <= 0.19, (name, peak)
        assert settle is not None and 0.36 <= settle <= 1.5, (name, settle)
    assert doc["vehicles_lost"] == [] and doc["completed"] and not doc["diverged"]


def test_end_to_end_as_a_user_runs_it(tmp_path: Path) -> None:
    """The shipped config, shortened, in a subprocess; then its tlog read back with pymavlink."""
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "quadlink",
            "fly",
            "--config",
            str(ROOT / "configs" / "formation.yaml"),
            "--duration",
            "14",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=900,  # a hang guard only: a cold compile of the kernels on a loaded machine is minutes
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"writing to {out}" in proc.stderr
    assert "OK: flight log" in proc.stdout
    doc = json.loads((out / "metrics.json").read_text())
    assert set(doc["vehicles"]) == {"leader", *(f"follower{i}" for i in range(1, 7))}
    for name, (peak, settle) in pulse_peaks(doc, 10.0).items():
        assert peak <= 0.2 and settle is not None and settle <= 3.0, (name, peak, settle)
    msgs = read_tlog(out / "flight.tlog")
    kinds = {m.get_type() for m in msgs}
    assert {
        "HEARTBEAT",
        "LOCAL_POSITION_NED",
        "ATTITUDE_QUATERNION",
        "SET_ATTITUDE_TARGET",
        "COMMAND_LONG",
        "COMMAND_ACK",
        "TIMESYNC",
        "DEBUG_FLOAT_ARRAY",
        "STATUSTEXT",
    } <= kinds
    setpoints = [m for m in msgs if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert {m.target_system for m in setpoints} == set(range(1, 8))
    signals = [m for m in msgs if m.get_type() == "DEBUG_FLOAT_ARRAY"]
    assert {m.get_srcSystem() for m in signals} == {255} and {m.array_id for m in signals} == set(range(7))
    acks = [m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == 176]
    assert len(acks) >= 7 and all(m.result == 0 for m in acks)
    # every vehicle landed and disarmed at the end
    last_hb = {m.get_srcSystem(): m for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() < 255}
    assert all(not hb.base_mode & 128 for hb in last_hb.values())


@pytest.mark.slow  # 66 s flights, through all three of the paper's events
@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_formation_meets_the_issue_figures(tmp_path: Path, personality: str) -> None:
    """The shipped flight through its three events (the 10 s gust, the leader's 50 s step,
    the 60 s gust) and their settling; the last 34 s of the 100 s mission are the same
    steady state again."""
    cfg = formation_config(tmp_path, sim={"personality": personality})
    code, doc = fly(cfg, tmp_path / "run", duration=66)
    assert code == 0
    _assert_paper_figures(doc)
    if personality == "ardupilot":
        msgs = read_tlog(tmp_path / "run" / "flight.tlog")
        last = {
            m.get_srcSystem(): m
            for m in msgs
            if m.get_type() == "PARAM_VALUE" and m.param_id == "GUID_OPTIONS"
        }
        assert set(last) == set(range(1, 8)) and all(int(m.param_value) & 8 for m in last.values())


def test_a_bad_link_20_percent_loss_50_25_ms_both_ways(tmp_path: Path) -> None:
    """Every link losing 20 % and delayed 50 +- 25 ms each way (a 100-110 ms loop), with the
    profile for real links: the mission completes, nobody is lost, no watch trips (separation,
    geofence, divergence). The followers are not a formation at that delay (the paper's laws
    want well under 50 ms: DESIGN.md s6), and the verdict says so, with exit 1. (The paper's
    own gains at this delay brought two followers 0.96 m apart: the separation watch held them.)"""
    cfg = formation_config(tmp_path, gains="real-link", sim={"faults": "loss=0.2,delay=0.05,jitter=0.025"})
    code, doc = fly(cfg, tmp_path / "run", duration=20)
    assert doc["completed"] and not doc["diverged"] and doc["vehicles_lost"] == []
    judged = ("oscillating: at its tilt limit", "out of tolerance:")
    assert all(e["what"].startswith(judged) for e in doc["events"]), doc["events"]  # no watch
    # README: up to about 50 mm in 20 s runs (0.03-46.8 mm in 13), by which packets the losses take
    assert doc["vehicles"]["leader"]["steady_mean_norm_m"] <= 0.1
    delays = doc["loop_delay_ms"].values()
    assert all(d is not None and 75.0 < d < 160.0 for d in delays), doc["loop_delay_ms"]
    assert code == 1 and doc["verdict"], doc["verdict"]


def test_a_follower_link_cut_for_5_s(tmp_path: Path) -> None:
    """follower2 (fleet index 2) loses its link 7-12 s into the mission: it fails safe on its
    side (PX4's offboard loss: hold where it is), the others keep formation through the 10 s
    gust, the run reports it. (The hexagon turns at 0.1 rad/s, so follower1's slot reaches the
    held follower2 about 10 s later: there the separation watch would hold the formation.)"""
    cfg = formation_config(tmp_path, sim={"faults": "@2:cut=7-12"})
    code, doc = fly(cfg, tmp_path / "run", duration=15)
    assert code == 1  # a lost vehicle is a flight that did not meet its limits
    assert doc["vehicles_lost"] == ["follower2"] and doc["completed"]
    what = [e for e in doc["events"] if e["vehicle"] == "follower2"]
    assert what[0]["what"].startswith("lost") and 7.0 < what[0]["t_s"] < 8.0
    assert "released" in what[1]["what"] and "AUTO.LOITER" in what[1]["what"]
    assert len(what) == 2 and 12.0 < what[1]["t_s"] < 14.0
    others = {k: v for k, v in pulse_peaks(doc, 10.0).items() if k != "follower2"}
    assert len(others) == 5 and all(p <= 0.2 for p, _ in others.values()), others
    msgs = read_tlog(tmp_path / "run" / "flight.tlog")
    # its own failsafe took it during the cut (the STATUSTEXT saying so was lost with the link):
    # the heartbeats after it show AUTO.LOITER, and no setpoint went to it after its loss
    modes = [m.custom_mode for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 3]
    assert (4 << 16 | 3 << 24) in modes[modes.index(6 << 16) :]
    lost_at = what[0]["t_s"]
    sent = tick_records(msgs, 2)
    assert sent and max(m.data[0] for m in sent) < lost_at


def test_a_lost_leader_makes_the_followers_hold_then_land(tmp_path: Path) -> None:
    cfg = formation_config(tmp_path, sim={"faults": "@0:cut=8-200"}, failsafe={"hold_s": 3})
    code, doc = fly(cfg, tmp_path / "run", duration=40)
    assert code == 1 and not doc["completed"]
    events = [(e["vehicle"], e["what"]) for e in doc["events"]]
    assert events[0][0] == "leader" and events[0][1].startswith("lost")
    assert any(v == "leader" and "followers hold" in w for v, w in events)
    msgs = read_tlog(tmp_path / "run" / "flight.tlog")
    followers = set(range(2, 8))
    modes = [(m.get_srcSystem(), m.text) for m in msgs if m.get_type() == "STATUSTEXT"]
    assert {s for s, t in modes if t == "Mode AUTO.LOITER"} >= followers
    assert {s for s, t in modes if t == "Landing detected: disarmed"} >= followers


def test_a_vehicle_that_does_not_answer_is_named(tmp_path: Path) -> None:
    cfg = formation_config(
        tmp_path,
        sim="none",
        vehicles=[{"name": "leader", "role": "leader", "url": "udpin:127.0.0.1:47311"}]
        + [{"name": f"f{i}", "role": "follower", "url": f"udpin:127.0.0.1:{47312 + i}"} for i in range(6)],
        timeouts={"connect_s": 1.0},
    )
    proc = subprocess.run(
        [sys.executable, "-m", "quadlink", "fly", "--config", str(cfg), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("quadlink: error: leader (udpin:127.0.0.1:47311)") and "no HEARTBEAT" in last


def test_preflight_refuses_a_formation_outside_its_geofence(tmp_path: Path) -> None:
    cfg = formation_config(tmp_path, limits={"geofence_enu_m": {"min": [-30, -30, -1], "max": [30, 30, 5]}})
    code, doc = fly(cfg, tmp_path / "run", duration=100)
    assert code == 1 and doc == {}  # nothing armed, nothing flown
    msgs = read_tlog(tmp_path / "run" / "flight.tlog")
    assert not [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == 400]


def _fly_in_background(out: Path, mission_s: float, *args: str) -> subprocess.Popen[str]:
    """``quadlink fly`` on the shipped config in a subprocess, returned once its flight log
    holds a control tick at mission_s (well into the mission), however long compiling takes."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "quadlink",
            "fly",
            "--config",
            str(ROOT / "configs" / "formation.yaml"),
            "--out",
            str(out),
            *args,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    tail = TlogTail(out / "flight.tlog")
    deadline = time.monotonic() + 900  # only against a hang: a cold compile on a slow machine is minutes
    while time.monotonic() < deadline and proc.poll() is None:
        if (tail.poll() or 0.0) >= mission_s:
            return proc
        time.sleep(0.05)
    proc.kill()
    raise AssertionError(
        f"the flight never reached mission time {mission_s} s: {proc.communicate()[1][-1500:]}"
    )


def test_kill_9_leaves_a_readable_log_and_no_simulator(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _fly_in_background(out, 4.0, "--quiet")
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=10)
    msgs = read_tlog(out / "flight.tlog")
    assert len(msgs) > 3000 and any(m.get_type() == "SET_ATTITUDE_TARGET" for m in msgs)
    sim_log = out / "sitl-mock.log"
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and "stopped at" not in sim_log.read_text():
        time.sleep(0.2)
    assert "stopped at" in sim_log.read_text()  # the embedded fleet noticed and exited


def test_ctrl_c_lands_and_writes_the_metrics(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _fly_in_background(out, 6.0)
    try:
        proc.send_signal(signal.SIGINT)
        # Longer than fly's own wait for the disarms (timeouts.disarm_s, 120 s): a hang guard,
        # never a race with the landing it waits for.
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, stderr[-1500:]
    assert "landing" in stderr and "INTERRUPTED" in stdout
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["interrupted"] and not doc["completed"]
    # the report of the interrupted flight, drawn only once every vehicle had landed
    assert (out / "report" / "index.html").is_file() and (out / "report" / "errors.png").is_file()
    assert stderr.index("waiting for them to disarm") < stderr.index("drawing the report")
    assert f"report {out / 'report' / 'index.html'}" in stdout
    # nothing of the landing is missing from the log: every vehicle told to land, and disarmed
    msgs = read_tlog(out / "flight.tlog")
    assert {m.target_system for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == 21} == set(
        range(1, 8)
    )
    last_hb = {m.get_srcSystem(): m for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() < 255}
    assert len(last_hb) == 7 and all(not hb.base_mode & 128 for hb in last_hb.values())


def test_a_second_ctrl_c_while_landing_leaves_at_once_naming_who_still_flies(tmp_path: Path) -> None:
    """The simulator frozen (SIGSTOP: nobody can land or answer), then Ctrl-C: every vehicle
    is told to land and waited for; a second Ctrl-C leaves the wait at once, exit 130, with
    one warning naming every vehicle still flying, and no traceback."""
    out = tmp_path / "run"
    proc = _fly_in_background(out, 3.0)
    sim = child_pid(proc.pid)
    assert sim is not None and b"sitl_mock" in Path(f"/proc/{sim}/cmdline").read_bytes()
    lines: queue.Queue[str] = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(x) for x in proc.stderr], daemon=True)  # type: ignore[union-attr]
    try:
        os.kill(sim, signal.SIGSTOP)
        proc.send_signal(signal.SIGINT)
        reader.start()
        said = []
        while not any("waiting for them to disarm" in x for x in said):
            said.append(lines.get(timeout=120))  # a hang guard: the line comes at once
        proc.send_signal(signal.SIGINT)
        os.kill(sim, signal.SIGCONT)  # so that fly's stop of its fleet is answered
        proc.wait(timeout=120)  # a hang guard: it leaves at once
        reader.join(timeout=30)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(sim, signal.SIGCONT)
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    stderr = "".join(said) + "".join(list(lines.queue))
    assert proc.returncode == 130, stderr[-1500:]
    assert "Traceback" not in stderr
    warning = [x for x in stderr.splitlines() if "interrupted again: still flying:" in x]
    assert len(warning) == 1, stderr[-1500:]
    names = ["leader", *(f"follower{i}" for i in range(1, 7))]
    assert all(n in warning[0] for n in names), warning
    msgs = read_tlog(out / "flight.tlog")
    told = {m.target_system for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == 21}
    assert told == set(range(1, 8))  # the first Ctrl-C told everyone
    last_hb = {m.get_srcSystem(): m for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() < 255}
    assert all(hb.base_mode & 128 for hb in last_hb.values())  # as named: last seen armed
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["interrupted"] and any("interrupted while landing" in e["what"] for e in doc["events"])


def test_a_vehicle_taken_over_is_released_not_fought(tmp_path: Path) -> None:
    """A ground station switches follower1 to AUTO.LOITER mid-flight (over sitl_mock's ground
    station link, as a pilot would): quadlink releases it and sends it nothing more."""
    import re
    import threading

    out = tmp_path / "run"
    took_over: list[float] = []

    def ground_station() -> None:
        # takes over at 5 s of mission time, whatever the machine's speed: the flight's own
        # log says when that is (the fleet runs in lockstep, so a wall-clock sleep would land
        # at a mission time that depends on how fast this machine is)
        TlogTail(out / "flight.tlog").wait_for(5.0)
        base = int(re.search(r"base port (\d+)", (out / "sitl-mock.log").read_text()).group(1))  # type: ignore[union-attr]
        gcs = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{base + 4030 + 1}", source_system=250, dialect="ardupilotmega"
        )
        gcs.mav.command_long_send(2, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0)  # PX4 AUTO.LOITER
        took_over.append(time.monotonic())
        gcs.close()

    thread = threading.Thread(target=ground_station, daemon=True)
    thread.start()
    code, doc = fly(formation_config(tmp_path), out, duration=12)
    thread.join(5)
    assert took_over and code == 1
    ev = [e for e in doc["events"] if e["vehicle"] == "follower1"]
    assert ev and ev[0]["what"] == "left offboard (now AUTO.LOITER): released, not fought"
    msgs = read_tlog(out / "flight.tlog")
    ticks = [m.data[0] for m in tick_records(msgs, 1)]
    assert 5.0 <= ev[0]["t_s"] < 12.0, ev
    assert ticks and max(ticks) <= ev[0]["t_s"] + 1e-6
    assert doc["vehicles"]["follower2"]["samples"] > doc["vehicles"]["follower1"]["samples"]


HEXAGON_AT_0 = [[5.196, 3, 0], [5.196, -3, 0], [0, -6, 0], [-5.196, -3, 0], [-5.196, 3, 0], [0, 6, 0]]


def test_geofence_in_flight_holds_the_vehicle_that_leaves_it(tmp_path: Path) -> None:
    """A static hexagon whose desired positions stay inside a box 2.4 cm wider than them: the
    10 s gust (+x, +y) pushes follower1 and follower2 out, and they are held, not chased."""
    cfg = formation_config(
        tmp_path,
        formation={"kind": "static", "offsets_m": HEXAGON_AT_0},
        limits={"geofence_enu_m": {"min": [-30, -30, -1], "max": [5.22, 30, 30]}},
    )
    code, doc = fly(cfg, tmp_path / "run", duration=12)
    assert code == 1
    fenced = {e["vehicle"] for e in doc["events"] if "outside the geofence" in e["what"]}
    assert fenced and fenced <= {"follower1", "follower2"}
    t_fenced = min(e["t_s"] for e in doc["events"] if "outside the geofence" in e["what"])
    assert 9.5 < t_fenced < 11.0
    msgs = read_tlog(tmp_path / "run" / "flight.tlog")
    for name in fenced:
        sysid = 1 + int(name[-1])
        texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT" and m.get_srcSystem() == sysid]
        assert "Mode AUTO.LOITER" in texts


def test_separation_in_flight_holds_the_formation(tmp_path: Path) -> None:
    """follower1 1.02 m behind the leader (the minimum is 1 m): the gust pushes it towards the
    leader, and the whole formation holds before they touch."""
    cfg = formation_config(
        tmp_path, formation={"kind": "static", "offsets_m": [[-1.02, 0, 0], *HEXAGON_AT_0[1:]]}
    )
    code, doc = fly(cfg, tmp_path / "run", duration=14)
    assert code == 1 and not doc["completed"]
    sep = [e for e in doc["events"] if "apart (minimum 1 m): formation holds" in e["what"]]
    assert sep and "leader and follower1" in sep[0]["what"] and 9.5 < sep[0]["t_s"] < 11.0


def test_a_short_dropout_resumes_with_integrators_reset(tmp_path: Path) -> None:
    """follower2's link drops for 0.7 s: long enough to be marked lost (0.5 s), short of PX4's
    COM_OF_LOSS_T (1 s). It is still in OFFBOARD when it comes back: it resumes, from zero."""
    cfg = formation_config(tmp_path, sim={"faults": "@2:cut=14-14.7"})
    code, doc = fly(cfg, tmp_path / "run", duration=22)
    assert code == 1 and doc["completed"]  # the loss is reported
    what = [e["what"] for e in doc["events"] if e["vehicle"] == "follower2"]
    assert what[0].startswith("lost") and "still in OFFBOARD: resumed (integrators reset)" in what[1], what
    msgs = read_tlog(tmp_path / "run" / "flight.tlog")
    sig = [(m.data[0], m.data[7:10]) for m in tick_records(msgs, 2)]
    after = [(t, p_hat) for t, p_hat in sig if t > 14.7]
    assert after and max(t for t, _ in sig) > 21.0  # it flew on to the end
    before = max(abs(x) for t, p_hat in sig if 11.0 < t < 14.0 for x in p_hat)
    assert max(abs(x) for x in after[0][1]) < before  # the ISMC adaptive term started again
    assert doc["vehicles"]["follower2"]["steady_mean_norm_m"] < 0.02
