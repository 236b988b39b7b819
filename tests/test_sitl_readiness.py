"""Readiness as real vehicles have it (no position until the estimate is valid, the pre-arm bit,
arming refused, ArduPilot's EKF_STATUS_REPORT), and the heading vehicles boot with.

The fleets run sped up; everything is read against the vehicle's own clock (the newest
time_boot_ms it has sent), never against a wall-clock window.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from sitl_client import Client

from sitl_mock.cli import build_parser, config_from_args
from sitl_mock.config import FleetConfig
from sitl_mock.fleet import Fleet
from sitl_mock.harness import free_base_port, running_fleet
from sitl_mock.readiness import EKF_ALL_GOOD

mav = mavutil.mavlink
PREARM = mav.MAV_SYS_STATUS_PREARM_CHECK


class Watch:
    """Everything a vehicle sends, each message with the vehicle time it came at."""

    def __init__(self, c: Client) -> None:
        self.c = c
        self.now_ms = 0
        self.got: dict[str, list[tuple[int, Any]]] = {}

    def until(self, t_ms: int, wall_s: float = 60.0) -> None:
        end = time.monotonic() + wall_s
        while self.now_ms < t_ms:
            assert time.monotonic() < end, f"the vehicle's clock did not reach {t_ms} ms"
            m = self.c.conn.recv_match(blocking=True, timeout=0.5)
            if m is None or m.get_srcSystem() != self.c.sysid:
                continue
            self.now_ms = max(self.now_ms, getattr(m, "time_boot_ms", 0))
            self.got.setdefault(m.get_type(), []).append((self.now_ms, m))

    def command(self, cmd: int, *params: float) -> tuple[int, int]:
        """(result, vehicle time of the answer)."""
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.c.conn.mav.command_long_send(1, 1, cmd, 0, *p)
        start = self.now_ms
        while True:
            self.until(self.now_ms + 10)
            for t, m in self.got.get("COMMAND_ACK", []):
                if t >= start and m.command == cmd:
                    self.got["COMMAND_ACK"].remove((t, m))
                    return int(m.result), t
            assert self.now_ms < start + 5000, f"no COMMAND_ACK for {cmd}"

    def times(self, kind: str) -> list[int]:
        return [t for t, _ in self.got.get(kind, [])]

    def texts(self) -> str:
        return "".join(m.text for _, m in self.got.get("STATUSTEXT", []))


def test_ardupilot_sends_no_position_until_its_ekf_has_an_origin() -> None:
    base = free_base_port(1, "ardupilot")
    cfg = FleetConfig(n=1, personality="ardupilot", base_port=base, speedup=40.0, ready_after_s=40.0)
    with running_fleet(cfg):
        c = Client(f"tcp:127.0.0.1:{base}")
        try:
            w = Watch(c)
            w.until(2000)
            # Before: nothing about the position, an EKF with an attitude only, no pre-arm.
            assert w.command(511, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10_000)[0] == 0  # asked early
            assert w.command(511, mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 200_000)[0] == 0  # 5 Hz
            assert w.command(400, 1)[0] == mav.MAV_RESULT_DENIED
            assert w.command(512, mav.MAVLINK_MSG_ID_HOME_POSITION)[0] == 0  # answered, nothing sent
            w.until(39_000)
            assert "PreArm: Need Position Estimate" in w.texts()
            for kind in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "HOME_POSITION"):
                assert w.times(kind) == [], kind
            ekf = w.got["EKF_STATUS_REPORT"]
            assert {m.flags for _, m in ekf} == {mav.EKF_ATTITUDE}
            assert sum(1 for t, _ in ekf if 10_000 <= t < 20_000) == pytest.approx(50, abs=2)
            assert all(not m.onboard_control_sensors_health & PREARM for _, m in w.got["SYS_STATUS"])
            assert all(m.onboard_control_sensors_present & PREARM for _, m in w.got["SYS_STATUS"])
            w.got.clear()
            w.until(43_000)
            # After: the stream asked for before (100 Hz), home, a healthy EKF, the pre-arm bit.
            local = w.times("LOCAL_POSITION_NED")
            assert local and local[0] >= 40_000
            late = [t for t in local if t >= 41_000]
            assert (len(late) - 1) / ((late[-1] - late[0]) / 1000.0) == pytest.approx(100.0, rel=0.03)
            assert w.times("GLOBAL_POSITION_INT") and w.times("HOME_POSITION")
            assert w.got["EKF_STATUS_REPORT"][-1][1].flags == EKF_ALL_GOOD == 831
            assert w.got["SYS_STATUS"][-1][1].onboard_control_sensors_health & PREARM
            assert w.command(512, mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT)[0] == 0
            assert w.command(400, 1)[0] == 0  # now it arms
        finally:
            c.close()


def test_px4_streams_position_early_home_at_3_s_and_arms_at_5_s() -> None:
    base = free_base_port(1)
    with running_fleet(FleetConfig(n=1, base_port=base, speedup=8.0)) as fleet:  # PX4's defaults
        assert fleet.readiness.ready_s == 5.0
        c = Client(f"udpin:127.0.0.1:{base}")
        try:
            w = Watch(c)
            w.until(500)
            assert w.command(512, mav.MAVLINK_MSG_ID_HOME_POSITION)[0] == mav.MAV_RESULT_FAILED
            result, at = w.command(400, 1)
            assert result == mav.MAV_RESULT_DENIED and at < 5000
            w.until(6500)
            assert "Arming denied: Resolve system health failures first" in w.texts()  # two chunks
            local = w.times("LOCAL_POSITION_NED")
            assert 1000 <= local[0] < 1100  # from about 1 s, before the estimate is valid
            home = w.times("HOME_POSITION")
            assert home and 3000 <= home[0] < 3100
            # (SYS_STATUS has no stamp: it is known by the stamps around it, one tick apart)
            status = w.got["SYS_STATUS"]
            assert all(not m.onboard_control_sensors_health & PREARM for t, m in status if t < 4990)
            assert all(m.onboard_control_sensors_health & PREARM for t, m in status if t >= 5000)
            assert "EKF_STATUS_REPORT" not in w.got  # PX4 has none
            assert (
                w.command(511, mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 100_000)[0] == mav.MAV_RESULT_UNSUPPORTED
            )
            assert w.command(400, 1)[0] == 0
        finally:
            c.close()


def test_ready_after_is_an_option_and_a_scenario_key(tmp_path: Path) -> None:
    def cfg(*argv: str) -> Any:
        return config_from_args(build_parser().parse_args(["--base-port", "20000", *argv]))

    assert cfg().ready_after_s is None
    assert cfg("--ready-after", "12.5").ready_after_s == 12.5
    scenario = tmp_path / "s.yaml"
    scenario.write_text("fleet: 1\nready_after_s: 7\n")
    assert cfg("--scenario", str(scenario)).ready_after_s == 7.0
    with pytest.raises(Exception, match="--ready-after"):
        cfg("--ready-after", "-1")


# --- heading ---------------------------------------------------------------------------------


def _yaws_ned(cfg: FleetConfig) -> list[float]:
    with Fleet(cfg, log=lambda _s: None) as f:
        f.tick()
        return [f._kinematics(i).euler[2] for i in range(cfg.n)]


def test_vehicles_boot_facing_north_unless_told_otherwise(tmp_path: Path) -> None:
    base = free_base_port(2)
    assert _yaws_ned(FleetConfig(n=2, base_port=base)) == pytest.approx([0.0, 0.0], abs=1e-9)
    assert _yaws_ned(FleetConfig(n=2, base_port=base, heading_deg=90.0)) == pytest.approx([math.pi / 2] * 2)
    # a vehicle the scenario turns keeps its own yaw; the other takes the heading
    scenario = tmp_path / "s.yaml"
    scenario.write_text(
        "vehicles:\n  - {spawn_enu_m: [0, 0, 0], yaw_deg: 180}\n  - {spawn_enu_m: [3, 0, 0]}\n"
    )
    cfg = config_from_args(
        build_parser().parse_args(["--scenario", str(scenario), "--heading", "-45", "--base-port", str(base)])
    )
    assert cfg.heading_deg == -45.0
    assert _yaws_ned(cfg) == pytest.approx([-math.pi, -math.pi / 4])  # NED yaw wraps to [-pi, pi)
    scenario.write_text("fleet: 2\nheading_deg: 30\n")
    cfg = config_from_args(build_parser().parse_args(["--scenario", str(scenario), "--base-port", str(base)]))
    assert _yaws_ned(cfg) == pytest.approx([math.radians(30.0)] * 2)


def test_a_heading_reaches_the_telemetry() -> None:
    base = free_base_port(1)
    with running_fleet(FleetConfig(n=1, base_port=base, speedup=4.0, heading_deg=90.0, ready_after_s=0.0)):
        c = Client(f"udpin:127.0.0.1:{base}")
        try:
            assert c.wait("ATTITUDE").yaw == pytest.approx(math.pi / 2, abs=1e-6)  # facing east
            assert c.wait("GLOBAL_POSITION_INT").hdg == 9000
        finally:
            c.close()
