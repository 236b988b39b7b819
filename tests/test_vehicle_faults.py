"""sitl_mock's faults of what a vehicle says (sitl_mock/faults.py), one kind at a time, over a
real UDP socket from an in-process fleet ticked by hand (simulated time only); the spec's
parser and its messages; and the laws' step cap (quadlink.control.timestep.MAX_STEP_S)."""

from __future__ import annotations

import itertools
import math
import socket
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from quadlink.control.ismc import Ismc, IsmcGains
from quadlink.control.rise import Rise, RiseGains
from quadlink.control.timestep import MAX_STEP_S, Clock
from sitl_mock.config import FleetConfig
from sitl_mock.faults import CLOCK_JUMP_MS, REBOOT_S, Faults, FaultSpecError, parse_spec
from sitl_mock.fleet import Fleet
from sitl_mock.harness import free_base_port


def _fly(spec: str, seconds: float, arm: bool = True) -> list[tuple[float, Any]]:
    """One vehicle, ticked for `seconds` of simulated time: (t, message) as it sent them."""
    base = free_base_port(1)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", base))  # where vehicle 0's offboard link sends
    rx.setblocking(False)
    fleet = Fleet(
        FleetConfig(n=1, base_port=base, ready_after_s=0.0, faults=parse_spec(spec, 1)), log=lambda _s: None
    )
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    out: list[tuple[float, Any]] = []
    try:
        if arm:
            assert fleet.autopilots[0].arm(True, True, t=0.0) == 0
        while fleet.t < seconds - 1e-9:
            fleet.tick()
            while True:
                try:
                    data = rx.recv(65536)
                except BlockingIOError:
                    break
                for m in parser.parse_buffer(data) or []:
                    out.append((fleet.t, m))
    finally:
        fleet.close()
        rx.close()
    return out


def _of(msgs: list[tuple[float, Any]], kind: str) -> list[tuple[float, Any]]:
    return [(t, m) for t, m in msgs if m.get_type() == kind]


def test_nan_inf_spike_and_clock_jump_fake_one_sample_or_a_window() -> None:
    msgs = _fly("nan=1.0,inf=1.5,spike=2.0-2.1,spike_m=1e30,clock_jump=2.5", 3.0)
    pos = _of(msgs, "LOCAL_POSITION_NED")
    nan = [t for t, m in pos if math.isnan(m.x)]
    inf = [t for t, m in pos if math.isinf(m.vx)]
    spiked = [t for t, m in pos if math.isfinite(m.x) and m.x > 1e29]
    assert len(nan) == 1 and nan[0] == pytest.approx(1.0, abs=0.021)
    assert len(inf) == 1 and inf[0] == pytest.approx(1.5, abs=0.021)
    assert len(spiked) == 5 and min(spiked) >= 2.0 - 1e-9 and max(spiked) < 2.1  # 0.1 s at 50 Hz
    jumped = [(t, m) for t, m in pos if m.time_boot_ms > t * 1000.0 + 1000.0]
    assert len(jumped) == 1 and jumped[0][1].time_boot_ms == round(jumped[0][0] * 1000.0) + CLOCK_JUMP_MS
    honest = [m for t, m in pos if t < 0.9]
    assert honest and all(math.isfinite(m.x) and abs(m.x) < 1.0 for m in honest)


def test_a_reboot_is_silence_then_a_new_clock_disarmed_from_sequence_zero() -> None:
    msgs = _fly("reboot=1.0", 4.0)
    during = [m for t, m in msgs if 1.0 + 0.01 < t < 1.0 + REBOOT_S - 0.01]
    assert during == []
    after = [(t, m) for t, m in msgs if t >= 1.0 + REBOOT_S]
    assert after and after[0][1].get_seq() == 0
    hb = [m for _t, m in after if m.get_type() == "HEARTBEAT"]
    assert hb and not hb[0].base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    stamps = [(t, m.time_boot_ms) for t, m in after if m.get_type() == "LOCAL_POSITION_NED"]
    assert stamps[0][1] < 50  # its clock starts again near 0 ...
    t, ms = stamps[-1]
    assert ms == round((t - 1.0 - REBOOT_S) * 1000.0)  # ... and counts from the boot


def test_a_second_talker_counts_its_own_sequence_and_says_disarmed() -> None:
    msgs = _fly("dup_sysid=1.0-2.0", 2.5)
    hb = [(t, m) for t, m in _of(msgs, "HEARTBEAT") if 1.0 <= t < 2.0]
    armed = [m for _t, m in hb if m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED]
    disarmed = [m for _t, m in hb if not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED]
    assert armed and disarmed and {m.get_srcSystem() for _t, m in hb} == {1}
    # two counters, each counting by one, half the range apart
    window = [m.get_seq() for t, m in msgs if 1.05 <= t < 1.5]
    gaps = {(b - a) % 256 for a, b in itertools.pairwise(window)}
    assert any(g > 64 for g in gaps)
    positions = [m for t, m in _of(msgs, "LOCAL_POSITION_NED") if 1.05 <= t < 2.0]
    assert any(m.x == 0.0 and m.z == 0.0 for m in positions)  # its own telemetry: at its origin
    assert not [m for t, m in _of(msgs, "HEARTBEAT") if t >= 2.05 and not m.base_mode & 128]


def test_a_spoofed_heartbeat_is_one_packet_in_the_hold_mode() -> None:
    msgs = _fly("spoof_heartbeat=1.0", 3.0)
    loiter = 4 << 16 | 3 << 24  # PX4 AUTO.LOITER
    forged = [(t, m) for t, m in _of(msgs, "HEARTBEAT") if m.get_seq() >= 200 and m.custom_mode == loiter]
    assert len(forged) == 1 and forged[0][0] == pytest.approx(1.0, abs=0.01)
    assert forged[0][1].base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED  # armed, as the vehicle is


def test_drift_runs_the_vehicles_clock_fast() -> None:
    msgs = _fly("drift=2000", 5.0, arm=False)
    t, m = _of(msgs, "LOCAL_POSITION_NED")[-1]
    assert m.time_boot_ms == round(t * 1000.0 * 1.002)
    assert m.time_boot_ms - round(t * 1000.0) >= 9  # 2000 ppm of 5 s


def test_the_spec_parser_names_the_key_and_what_was_expected() -> None:
    up, down = parse_spec("@1:nan=3,inf=4,spike=5-6,spike_m=50,reboot=7,dup_sysid=8-9,drift=-50", 2)[1]
    assert up.nan == (3.0,) and up.inf == (4.0,) and up.spike == ((5.0, 6.0),) and up.spike_m == 50.0
    assert up.reboot == (7.0,) and up.dup_sysid == ((8.0, 9.0),) and up.drift == -50.0
    assert down == Faults() and up.tampers and not up.active  # the vehicle's sayings, up only
    assert parse_spec("up.clock_jump=1", 1)[0][0].clock_jump == (1.0,)
    cases = {
        "down.nan=3": (
            "down.nan: what the vehicle says is faked on the vehicle -> client direction only (up.)"
        ),
        "spike=6-5": "spike=6-5: expected start-end with 0 <= start < end",
        "cut=6-5": "cut=6-5: expected start-end with 0 <= start < end",
        "cut=5": "cut=5: expected start-end in seconds, e.g. cut=5-7.5",
        "cut=-1-5": "cut=-1-5: expected start-end with 0 <= start < end",
        "@1": "@1: expected @vehicles:faults, e.g. @0,2:loss=0.2",
        "@0:": "@0: expected @vehicles:faults, e.g. @0,2:loss=0.2",
        "reboot=-1": "reboot=-1: expected a time in seconds >= 0",
        "nan=soon": "nan=soon: expected a number (could not convert string to float: 'soon')",
        "drift=1e6": "drift=1e6: expected parts per million within +-10000",
        "spike_m=0": "spike_m=0: expected metres, non-zero, within a float32 (1e38)",
        "loss=2": "loss=2: expected a probability in [0, 1]",
    }
    for spec, message in cases.items():
        with pytest.raises(FaultSpecError) as err:
            parse_spec(spec, 1)
        assert str(err.value) == message
    for spec in ("nope=1", "nope=soon"):  # the key is named before its value is read
        with pytest.raises(
            FaultSpecError, match=r"unknown fault 'nope' \(known: loss, .*, spoof_heartbeat, drift\)"
        ):
            parse_spec(spec, 1)
    # an exponent's '-' is not the window's
    assert parse_spec("cut=1e-3-5", 1)[0][0].cuts == ((1e-3, 5.0),)


def test_a_telemetry_gap_is_integrated_as_one_capped_step() -> None:
    """A 0.49 s gap between two ticks (it happened) steps every integrator by MAX_STEP_S, not
    by the gap: the state is held over the rest of it."""
    clock = Clock("test")
    assert clock.step(0.0) is None and clock.step(0.02) == pytest.approx(0.02)
    assert clock.step(0.51) == MAX_STEP_S
    one = np.ones(3)
    ismc = Ismc(IsmcGains(one, one, 0 * one, 0 * one))
    e, e_dot = np.full((1, 3), 0.5), np.zeros((1, 3))
    ismc.update(0.0, e, e_dot)
    ismc.update(0.49, e, e_dot)
    assert ismc.p_hat[0] == pytest.approx(MAX_STEP_S * 0.5 * one)  # dP = dt s, s = mu e
    rise = Rise(RiseGains(one, one, one, 0 * one))
    rise.update(0.0, e, e_dot)
    rise.update(0.49, e, e_dot)
    uncapped = Rise(RiseGains(one, one, one, 0 * one))
    uncapped.clock.max_step_s = math.inf
    uncapped.update(0.0, e, e_dot)
    uncapped.update(0.49, e, e_dot)
    assert np.all(uncapped.integral > 4.0 * rise.integral) and np.all(rise.integral > 0.0)
