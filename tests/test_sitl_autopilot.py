"""The autopilots' own attitude and thrust paths (``attitude: autopilot``, the default), against
what real PX4 SIH and ArduPilot Copter SITL measure (DESIGN.md s6), and the companion path kept
exactly as it was.

The step tests fly a real client over real sockets, in lockstep: every setpoint answers the
newest LOCAL_POSITION_NED, so a step commanded at a telemetry stamp acts from that stamp on, and
everything is timed in the vehicle's own time (ATTITUDE at 100 Hz). The thrust tests step the
fleet directly (``Fleet.tick``): what they measure is the plant, not the link.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from companion_reference import CASES, fly
from sitl_client import Client, quat_ned
from steptest import StepResponse, step_response

from sitl_mock.autopilot import Setpoint
from sitl_mock.cli import build_parser, config_from_args
from sitl_mock.config import FleetConfig
from sitl_mock.fleet import Fleet
from sitl_mock.harness import free_base_port, running_fleet

REFERENCE = Path(__file__).parent / "data" / "companion_reference.json"
STEP = math.radians(10.0)
# (vehicle time [s], axis, target [rad]): roll and pitch steps from a hover and back
STEPS = ((6.0, "roll", STEP), (8.0, "roll", 0.0), (10.0, "pitch", STEP), (12.0, "pitch", 0.0))
HOVER = {"px4": 0.5, "ardupilot": 0.355}
HOVER_Z = 3.0  # m


def _step_flight(personality: str) -> list[StepResponse]:
    """Take off to a hover on a client-side height hold, then the steps of STEPS, each measured
    on ATTITUDE over the 1.9 s after it."""
    base = free_base_port(1, personality)
    # Until the client answers, a lockstep fleet runs paced (slowly here: the client's set-up
    # takes little of the vehicle's time); from the first answer on it waits for every answer.
    cfg = FleetConfig(
        n=1, personality=personality, base_port=base, speedup=0.5, lockstep=True, ready_after_s=0.0
    )
    attitude: list[tuple[float, float, float]] = []  # (t [s], roll, pitch), NED/FRD
    step_at: dict[int, float] = {}
    with running_fleet(cfg):
        url = f"tcp:127.0.0.1:{base}" if personality == "ardupilot" else f"udpin:127.0.0.1:{base}"
        c = Client(url)
        try:
            c.wait("HEARTBEAT")
            if personality == "ardupilot":
                assert c.ap_mode(4) == 0 and c.param_set("GUID_OPTIONS", 8) == 8  # GUIDED, thrust
            assert c.command(511, 30, 10_000) == 0  # ATTITUDE at 100 Hz
            wall_end = time.monotonic() + 60.0
            roll = pitch = 0.0
            t0_ms: int | None = None  # the first answered stamp: the schedule counts from it
            while time.monotonic() < wall_end:
                m = c.conn.recv_match(blocking=True, timeout=2.0)
                assert m is not None, "lockstep stalled"
                if m.get_type() == "ATTITUDE":
                    attitude.append((m.time_boot_ms / 1000.0, m.roll, m.pitch))
                if m.get_type() != "LOCAL_POSITION_NED":
                    continue
                ms = m.time_boot_ms
                t0_ms = ms if t0_ms is None else t0_ms
                elapsed = ms - t0_ms
                if elapsed > 14_000:
                    break
                # Commands go before the answer: they act at this boundary, in every run.
                if elapsed == 0:
                    c.conn.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # arm
                if elapsed == 1300 and personality == "px4":  # more than a second of setpoints
                    c.conn.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)  # OFFBOARD
                for k, (t_s, axis, target) in enumerate(STEPS):
                    if elapsed == round(t_s * 1000.0):
                        step_at[k] = ms / 1000.0
                        roll, pitch = (target, pitch) if axis == "roll" else (roll, target)
                # Height held by the client, as any offboard script does; ArduPilot's angle
                # boost already divides the throttle by the tilt's cosine, PX4 takes it as thrust.
                thrust = HOVER[personality] + 0.08 * (HOVER_Z + m.z) + 0.12 * m.vz
                if elapsed < 3000:
                    thrust = max(thrust, HOVER[personality] + 0.1)  # off the ground
                if personality == "px4":
                    thrust /= math.cos(roll) * math.cos(pitch)
                thrust = min(max(thrust, 0.0), 1.0)
                c.attitude(quat_ned(roll, pitch, 0.0), thrust, echo_ms=ms)
        finally:
            c.close()
    samples = np.array(attitude)
    assert len(step_at) == len(STEPS), "not every step was flown"
    out = []
    for k, (_t, axis, target) in enumerate(STEPS):
        t0 = step_at[k]
        before = 0.0 if target else STEP
        window = (samples[:, 0] >= t0) & (samples[:, 0] < t0 + 1.9)
        column = 1 if axis == "roll" else 2
        out.append(step_response(samples[window, 0], samples[window, column], t0, before, target))
    late = samples[samples[:, 0] > step_at[0], 0]
    rate = (len(late) - 1) / (late[-1] - late[0])  # on the 250 Hz tick grid: 8 and 12 ms apart
    assert rate == pytest.approx(100.0, rel=0.02)  # measured at 100 Hz of vehicle time
    return out


@pytest.mark.parametrize(
    ("personality", "dead_ms", "rise_s"),
    [
        # the real rows +-25 %: ArduPilot 60-80 ms, 0.30-0.32 s; PX4 SIH 80-96 ms, 0.29-0.34 s
        ("ardupilot", (45.0, 100.0), (0.225, 0.40)),
        ("px4", (60.0, 120.0), (0.22, 0.425)),
    ],
)
def test_attitude_steps_respond_as_the_real_autopilots_do(
    personality: str, dead_ms: tuple[float, float], rise_s: tuple[float, float]
) -> None:
    for r in _step_flight(personality):
        assert dead_ms[0] <= r.dead_time_s * 1000.0 <= dead_ms[1], r
        assert rise_s[0] <= r.rise_s <= rise_s[1], r
        assert r.overshoot <= 0.05, r
        assert r.within_10pct_s < 0.6, r


def test_the_step_measurement_on_a_known_response() -> None:
    """A first-order lag of 0.1 s behind 50 ms of dead time, sampled at 100 Hz."""
    t = np.arange(0.0, 2.0, 0.01)
    y = np.where(t > 0.05, 1.0 - np.exp(-(t - 0.05) / 0.1), 0.0) * 2.0
    r = step_response(t, y, 0.0, 0.0, 2.0)
    assert r.dead_time_s == pytest.approx(0.06)  # the first sample past 5 %: 0.0551 s
    assert r.rise_s == pytest.approx(0.1 * math.log(9.0), abs=0.002)
    assert r.overshoot == 0.0
    assert r.within_10pct_s == pytest.approx(0.05 + 0.1 * math.log(10.0), abs=0.01)
    down = step_response(t, 2.0 - y, 0.0, 2.0, 0.0)  # a step down reads the same
    assert down == pytest.approx(r)


# --- thrust ----------------------------------------------------------------------------------


def _throttle_flight(personality: str, throttle: Callable[[float], float], until_s: float) -> np.ndarray:
    """A vehicle flown level on a throttle schedule by Fleet.tick(): rows (t, height, climb rate)
    as its telemetry reports them."""
    cfg = FleetConfig(
        n=1, personality=personality, base_port=free_base_port(1, personality), ready_after_s=0.0
    )
    rows = []
    with Fleet(cfg, log=lambda _s: None) as f:
        ap = f.autopilots[0]
        if personality == "ardupilot":
            ap.params["GUID_OPTIONS"] = 8.0
            assert ap.set_mode("GUIDED", f.t, True) == 0
        assert ap.arm(True, True, t=f.t) == 0
        while f.t < until_s:
            level = (0.0, 0.0, math.pi / 2)  # facing north
            ap.on_setpoint(Setpoint("attitude", f.t, eta_enu_flu=level, thrust=throttle(f.t)))
            if personality == "px4" and ap.mode != "OFFBOARD" and f.t > 1.2:
                assert ap.set_mode("OFFBOARD", f.t, bool(f.state.landed[0])) == 0
            f.tick()
            k = f._kinematics(0)
            rows.append((f.t, -k.pos_ned[2], -k.vel_ned[2]))
    return np.array(rows)


def _accel(rows: np.ndarray, t0: float, t1: float) -> float:
    a, b = rows[np.argmin(abs(rows[:, 0] - t0))], rows[np.argmin(abs(rows[:, 0] - t1))]
    return float((b[2] - a[2]) / (b[0] - a[0]))


@pytest.mark.parametrize(("personality", "slope"), [("ardupilot", 18.6), ("px4", 9.81 / 0.5)])
def test_thrust_near_hover(personality: str, slope: float) -> None:
    """ArduPilot (GUID_OPTIONS = 8): hovers at 0.355 and one unit of throttle near hover gives
    18.6 m/s^2 (MOT_THST_EXPO shaped), as real Copter SITL; PX4 SIH: linear through 0.5."""
    hover, dt = HOVER[personality], 0.03

    def schedule(t: float) -> float:
        if t < 3.0:  # up, then settle at the hover throttle
            return hover + 0.1 if t < 2.0 else hover
        if 5.0 <= t < 6.0:
            return hover + dt
        if 7.0 <= t < 8.0:
            return hover - dt
        return hover

    rows = _throttle_flight(personality, schedule, 8.5)
    assert abs(_accel(rows, 4.0, 4.9)) < 0.05  # it hovers at the hover throttle
    up, down = _accel(rows, 5.4, 5.95), _accel(rows, 7.4, 7.95)  # past the motors' lag
    assert (up - down) / (2.0 * dt) == pytest.approx(slope, rel=0.05 if personality == "px4" else 0.15)
    if personality == "px4":
        assert up == pytest.approx(-down, rel=0.15)  # linear: the same either side


def test_ardupilot_spools_up_before_it_lifts() -> None:
    """Throttle from the ground: almost no lift for the first second (spool-up), then a climb."""
    rows = _throttle_flight("ardupilot", lambda t: 0.0 if t < 1.0 else 0.45, 3.5)
    height = {round(t, 3): z for t, z, _ in rows}
    assert height[2.0] < 0.02  # 1 s of throttle: still on the ground
    assert height[3.5] > 0.5  # and then it flies
    px4 = _throttle_flight("px4", lambda t: 0.6, 2.5)  # no spool-up: climbing once in OFFBOARD
    assert px4[-1, 1] > 0.5


def test_the_autopilot_path_is_the_default_and_the_hover_is_not_the_parameter() -> None:
    base = free_base_port(1, "ardupilot")
    with running_fleet(FleetConfig(n=1, personality="ardupilot", base_port=base, speedup=4.0)) as fleet:
        assert fleet.cfg.attitude == "autopilot"
        c = Client(f"tcp:127.0.0.1:{base}")
        try:
            c.conn.mav.param_request_read_send(1, 1, b"MOT_THST_HOVER", -1)
            assert c.wait(
                "PARAM_VALUE", lambda m: m.param_id == "MOT_THST_HOVER"
            ).param_value == pytest.approx(0.39)
        finally:
            c.close()
        assert fleet.autopilots[0].hover == pytest.approx(0.355)


# --- the companion path ------------------------------------------------------------------------


def test_companion_attitude_flies_exactly_as_before() -> None:
    """attitude: companion (rise and stock) gives the states recorded on the code before the
    autopilot paths, to the last bit (tests/companion_reference.py)."""
    reference = json.loads(REFERENCE.read_text())
    for case in CASES:
        got = fly(case, {"attitude": "companion", "ready_after_s": 0.0})
        assert got == reference[case["name"]], case["name"]


def test_attitude_is_chosen_on_the_command_line_and_in_a_scenario(tmp_path: Path) -> None:
    def cfg(*argv: str) -> Any:
        return config_from_args(build_parser().parse_args(["--base-port", "20000", *argv]))

    assert cfg().attitude == "autopilot"
    assert cfg("--attitude", "companion", "--companion", "stock").attitude == "companion"
    scenario = tmp_path / "s.yaml"
    scenario.write_text("fleet: 2\nattitude: companion\nready_after_s: 0\n")
    got = cfg("--scenario", str(scenario))
    assert (got.attitude, got.ready_after_s) == ("companion", 0.0)
    assert cfg("--scenario", str(scenario), "--attitude", "autopilot").attitude == "autopilot"
    scenario.write_text("fleet: 2\nattitude: rise\n")
    with pytest.raises(Exception, match="attitude: expected autopilot or companion"):
        cfg("--scenario", str(scenario))
