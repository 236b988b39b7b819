"""``quadlink fly`` against vehicles (or a man in the middle) that say what is not so, over
real sockets: sitl_mock's vehicle-side faults (sitl_mock/faults.py: nan, inf, spike,
clock_jump, reboot, dup_sysid, spoof_heartbeat, drift) on an embedded lockstep fleet, a killed
external fleet, a leader's link cut past its autopilot's timeout. Every assertion is read from
the flight log (flight.tlog) and metrics.json; every time is the fleet's simulated time or the
loop's own clock as the flight recorded it.

(tests/test_fly.py covers the follower link cut, the leader lost for good, a pilot's take-over,
the short dropout, kill -9 of quadlink itself and Ctrl-C: not repeated here.)
"""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from quadlink.config.scenario import load_scenario
from quadlink.fly import embedded
from tests.flyhelp import TlogTail, fly, formation_config, read_tlog, tick_records

NAV_LAND = 21
ARMED = 128
PX4_OFFBOARD = 6 << 16
TILT_LIMIT_DEG = 45.0  # configs/formation.yaml's limits.max_tilt_deg


def _events(doc: dict[str, Any], vehicle: str) -> list[str]:
    return [e["what"] for e in doc["events"] if e["vehicle"] == vehicle]


def _assert_setpoints_sane(msgs: list[Any]) -> int:
    """No SET_ATTITUDE_TARGET to any vehicle with a non-finite quaternion or thrust, thrust
    outside 0..1 or a tilt past the limit (plus the guard's 1 deg of rounding)."""
    setpoints = [m for m in msgs if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert setpoints
    for m in setpoints:
        q = np.array(m.q, dtype=np.float64)
        assert np.all(np.isfinite(q)) and math.isfinite(m.thrust), m
        assert 0.0 <= m.thrust <= 1.0, m
        _w, x, y, _z = q / np.linalg.norm(q)
        cos_tilt = 1.0 - 2.0 * (x * x + y * y)  # the body z axis against the vertical
        assert math.degrees(math.acos(max(-1.0, min(1.0, cos_tilt)))) <= TILT_LIMIT_DEG + 1.0, m
    return len(setpoints)


def _land_commands(msgs: list[Any], sysid: int) -> list[Any]:
    return [
        m
        for m in msgs
        if m.get_type() == "COMMAND_LONG" and m.command == NAV_LAND and m.target_system == sysid
    ]


def _last_heartbeats(msgs: list[Any]) -> dict[int, Any]:
    return {m.get_srcSystem(): m for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() < 255}


def test_values_no_controller_may_take_are_refused_and_the_flight_goes_on(tmp_path: Path) -> None:
    """One flight, faults that do not interfere: NaN, +inf and a 1e30 m spike on the leader and
    on follower3, a clock jump of an hour on follower5, one forged heartbeat (AUTO.LOITER) on
    follower6, and follower2's crystal 5000 ppm fast (its clock offset must be followed; the
    jumped one must not move)."""
    faults = (
        "@0:nan=1.0,inf=1.5,spike=2.0-2.1;@3:nan=1.2,inf=1.7,spike=2.5-2.6;"
        "@5:clock_jump=2.0;@6:spoof_heartbeat=2.2;@2:drift=5000"
    )
    duration = 6.0
    cfg = formation_config(tmp_path, sim={"faults": faults})
    code, doc = fly(cfg, tmp_path / "run", duration=duration)
    assert doc["completed"] and doc["vehicles_lost"] == [] and not doc["diverged"], doc["events"]
    assert code == 0, doc["verdict"]  # refusals alone do not fail a flight
    msgs = read_tlog(tmp_path / "run" / "flight.tlog")
    _assert_setpoints_sane(msgs)
    # every refusal counted, and reported
    refused = doc["refused"]
    for name, spiked in (("leader", 5), ("follower3", 5)):  # 0.1 s of spike at 50 Hz
        assert refused[name]["LOCAL_POSITION_NED"] >= 2 + spiked, refused
        assert any(w.startswith("refused LOCAL_POSITION_NED") for w in _events(doc, name)), doc["events"]
    assert refused["follower5"]["position stamp"] == 1, refused
    assert any("position stamp" in w for w in _events(doc, "follower5"))
    # the controllers' state stayed finite: every tick's signals, every vehicle, to the end
    for index in range(7):
        ticks = tick_records(msgs, index)
        data = np.array([m.data[:30] for m in ticks], dtype=np.float64)
        assert np.all(np.isfinite(data)), index
        assert data[-1, 0] >= duration - 0.05, (index, data[-1, 0])
    # the jumped clock did not move the mission clock: the mission lasted its length in
    # simulated time, ticked every period by follower5 too
    f5 = np.array([m.data[0] for m in tick_records(msgs, 5)])
    assert abs(doc["duration_s"] - duration) < 0.05 and f5.max() < duration + 0.05
    assert np.all(np.diff(f5) > 0.0) and np.max(np.diff(f5)) <= 0.04 + 1e-9
    offsets = doc["clock_offset_ms"]
    assert offsets["follower5"]["end"] == offsets["follower5"]["start"]
    # follower2's crystal: 5000 ppm of the ~6 s since it booted... followed, within a few ms
    drift_ms = offsets["follower2"]["end"] - offsets["follower2"]["start"]
    assert 5000e-6 * duration * 1000.0 * 0.6 < drift_ms < 5000e-6 * duration * 1000.0 * 1.4, offsets
    # the forged heartbeat did reach quadlink, and changed nothing: follower6 flew to the end
    modes6 = [m.custom_mode for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 7]
    assert (4 << 16 | 3 << 24) in modes6[modes6.index(PX4_OFFBOARD) :]
    assert not [w for w in _events(doc, "follower6") if "released" in w]
    # in tolerance at the end, and nobody left armed
    for name, v in doc["vehicles"].items():
        assert v["steady_mean_norm_m"] < 0.05, (name, v["steady_mean_norm_m"])
    last = _last_heartbeats(msgs)
    assert len(last) == 7 and all(not hb.base_mode & ARMED for hb in last.values())


def test_a_held_position_jump_taken_as_an_estimator_reset_does_not_fly_the_vehicle_away(
    tmp_path: Path,
) -> None:
    """follower2 reports itself 20 m north for 2 s: long enough for quadlink to take it as an
    estimator reset (trust.RESET_SAMPLES), which puts it 20 m from its slot (inside the
    geofence: limits.max_error_m, 10 m, is what must catch it). The divergence
    watch holds it (its autopilot's own position hold, which knows where it is) and lands it:
    it is not chased 20 m south."""
    cfg = formation_config(tmp_path, sim={"faults": "@2:spike=2-4,spike_m=20"}, failsafe={"hold_s": 1})
    code, doc = fly(cfg, tmp_path / "run", duration=6)
    assert code == 1
    what = _events(doc, "follower2")
    assert any("taken as an estimator reset" in w for w in what), what
    assert any(w.startswith("diverging: an error of") and "holding, then landing" in w for w in what), what
    msgs = read_tlog(tmp_path / "run" / "flight.tlog")
    _assert_setpoints_sane(msgs)
    assert _land_commands(msgs, 3)
    # its true position (the reports outside the spike) stayed near where the spike found it
    true_north = [
        m.x for m in msgs if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 3 and abs(m.x) < 15
    ]
    assert max(true_north) - min(true_north) < 2.0, (min(true_north), max(true_north))
    # what it was sent after the reset was the hold, not a chase: few setpoints, then none
    ticks = [m.data[0] for m in tick_records(msgs, 2)]
    assert max(ticks) < 3.0
    last = _last_heartbeats(msgs)
    assert not last[3].base_mode & ARMED


def test_a_reboot_and_a_second_talker(tmp_path: Path) -> None:
    """follower3's autopilot reboots at 2 s (its motors stop, it comes back disarmed on its
    clock from 0); from 1.5 s to 3.5 s a second talker uses follower5's system id, saying
    disarmed. Both are reported; the rebooted one is released and told to land; follower5 is
    told to land to the end, its twin's 'disarmed' heartbeats notwithstanding."""
    cfg = formation_config(
        tmp_path,
        sim={"faults": "@3:reboot=2;@5:dup_sysid=1.5-3.5"},
        timeouts={"disarm_s": 4},
    )
    code, doc = fly(cfg, tmp_path / "run", duration=5)
    assert code == 1
    f3 = _events(doc, "follower3")
    assert any(w.startswith("rebooted: its clock went back") for w in f3), f3
    told = [e for e in doc["events"] if e["vehicle"] == "follower3" and "rebooted mid-mission" in e["what"]]
    assert len(told) == 1 and "released, told to land" in told[0]["what"], f3
    # its mission clock went on through the reboot: not thousands of seconds of silence
    assert 2.0 < told[0]["t_s"] < 5.0, told
    f5 = _events(doc, "follower5")
    assert any("a second talker uses system 6 component 1" in w for w in f5), f5
    msgs = read_tlog(tmp_path / "run" / "flight.tlog")
    _assert_setpoints_sane(msgs)
    assert _land_commands(msgs, 4)
    stamps4 = [
        m.time_boot_ms for m in msgs if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 4
    ]
    assert min(stamps4[len(stamps4) // 2 :]) < 5000  # it did come back on a new clock
    # the twin said disarmed while follower5 flew, armed ...
    hb6 = [m for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 6]
    assert any(not m.base_mode & ARMED for m in hb6) and any(m.base_mode & ARMED for m in hb6)
    # ... and follower5 was told to land again and again to the end (its landing cannot be
    # confirmed by heartbeats a second talker also sends): named at exit
    assert len(_land_commands(msgs, 6)) >= 3
    assert any(
        e["vehicle"] == "fleet" and "still flying at exit" in e["what"] and "follower5" in e["what"]
        for e in doc["events"]
    ), doc["events"]


def test_a_leader_link_cut_past_its_autopilot_timeout_lands_it_when_it_comes_back(tmp_path: Path) -> None:
    """The leader's link is cut 2-4.5 s (PX4's COM_OF_LOSS_T is 1 s: its own failsafe holds
    it): the followers hold, then land; the leader, back while quadlink still runs, is told
    to land then, and at the end until it is seen disarmed."""
    cfg = formation_config(tmp_path, sim={"faults": "@0:cut=2-4.5"}, failsafe={"hold_s": 4})
    code, doc = fly(cfg, tmp_path / "run", duration=12)
    assert code == 1 and not doc["completed"]
    lead = [e for e in doc["events"] if e["vehicle"] == "leader"]
    assert lead[0]["what"].startswith("lost") and 2.0 < lead[0]["t_s"] < 3.0, lead
    back = [e for e in lead if e["what"].startswith("link back")]
    assert back and "AUTO.LOITER" in back[0]["what"] and "told to land" in back[0]["what"], lead
    assert 4.5 <= back[0]["t_s"] < 6.0  # while the followers still hold (until 2.5 + 4 s)
    msgs = read_tlog(tmp_path / "run" / "flight.tlog")
    lands = _land_commands(msgs, 1)
    assert lands
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT" and m.get_srcSystem() == 1]
    assert "Mode AUTO.LAND" in texts or any("Landing" in t for t in texts), texts[-10:]
    last = _last_heartbeats(msgs)
    assert len(last) == 7 and all(not hb.base_mode & ARMED for hb in last.values())


def _start_external_fleet(tmp_path: Path) -> tuple[subprocess.Popen[bytes], Path, list[tuple[str, str, str]]]:
    """The formation's fleet as its own sitl-mock process (lockstep, free ports), as a user
    would start one: (process, its log, [(name, role, url)])."""
    s = load_scenario(formation_config(tmp_path, "embedded"))
    scenario = tmp_path / "fleet.yaml"
    scenario.write_text(yaml.safe_dump(embedded.sim_scenario(s), sort_keys=False), encoding="utf-8")
    log = tmp_path / "sitl-mock.log"
    cmd = [sys.executable, "-m", "sitl_mock", "--scenario", str(scenario), "--base-port", "auto"]
    cmd += ["--speedup", "10", "--lockstep", "--lockstep-hz", "50"]
    with log.open("wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    deadline = time.monotonic() + 180  # only against a hang: a cold kernel compile is minutes
    while time.monotonic() < deadline and proc.poll() is None:
        text = log.read_text(errors="replace")
        m = re.search(r"sitl-mock: base port (\d+)", text)
        if m and "sitl-mock: ready" in text:
            base = int(m.group(1))
            by_name = {v.name: v.role for v in s.vehicles}
            names = embedded.fleet_order(s)
            return proc, log, [(n, by_name[n], f"udpin:127.0.0.1:{base + i}") for i, n in enumerate(names)]
        time.sleep(0.05)
    proc.kill()
    raise AssertionError(f"sitl-mock did not start: {log.read_text(errors='replace')[-1500:]}")


def test_a_killed_fleet_is_noticed_on_the_loops_clock(tmp_path: Path) -> None:
    """kill -9 of the external sitl-mock mid-flight: its vehicles' clocks stop with it, so
    quadlink judges the silence on its own loop clock (mission.WALL_LOSS_S, 1 s), names every
    vehicle lost, exits non-zero, and waits for the lost ones LOST_LAND_WAIT_S (5 s), not the
    disarm timeout (120 s). The times asserted are the ones the flight recorded."""
    sim, _log, vehicles = _start_external_fleet(tmp_path)
    try:
        cfg = formation_config(
            tmp_path,
            sim="none",
            vehicles=[{"name": n, "role": r, "url": u} for n, r, u in vehicles],
        )
        out = tmp_path / "run"
        argv = [sys.executable, "-m", "quadlink", "fly", "--config", str(cfg), "--out", str(out)]
        fly_proc = subprocess.Popen(
            [*argv, "--duration", "30", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        try:
            TlogTail(out / "flight.tlog").wait_for(2.0, give_up_wall_s=300)
            sim.send_signal(signal.SIGKILL)
            sim.wait(10)
            # a hang guard, not a timing: the flight ends on its own well before
            _stdout, stderr = fly_proc.communicate(timeout=150)
        finally:
            if fly_proc.poll() is None:
                fly_proc.kill()
    finally:
        if sim.poll() is None:
            sim.kill()
            sim.wait(10)
    assert fly_proc.returncode == 1, stderr[-1500:]
    doc = json.loads((out / "metrics.json").read_text())
    names = sorted(n for n, _r, _u in vehicles)
    assert doc["vehicles_lost"] == names and not doc["completed"]
    lost = [e for e in doc["events"] if e["what"].startswith("lost: no telemetry for")]
    assert sorted(e["vehicle"] for e in lost) == names
    for e in lost:  # silent for about WALL_LOSS_S of the loop's clock when judged
        age = float(re.search(r"no telemetry for ([0-9.]+) s", e["what"]).group(1))  # type: ignore[union-attr]
        assert 0.9 < age < 2.0, e  # README: lost within about 1 s (a loaded loop judges late, never early)
    judged = [e["loop_s"] for e in lost]
    assert max(judged) - min(judged) < 0.2  # the fleet at once, one pass of the watch
    ends = [e for e in doc["events"] if e["vehicle"] == "fleet"]
    assert any("every vehicle lost" in e["what"] for e in ends), ends
    still = next(e for e in ends if "still flying at exit" in e["what"])
    assert all(n in still["what"] for n in names)
    # the end waited for the lost ones LOST_LAND_WAIT_S of the loop's clock, and told them
    # to land all the while (a link that came back would hear it)
    assert 4.5 < still["loop_s"] - max(judged) < 15.0, (still["loop_s"], max(judged))
    msgs = read_tlog(out / "flight.tlog")
    assert {m.target_system for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == NAV_LAND} == set(
        range(1, 8)
    )
