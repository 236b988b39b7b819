"""More of what a client can ask: takeoff, position and torque setpoints, body rates, the
stock attitude loop, many origins on one geodetic frame, scenario files, legacy messages."""

import math
import re
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav
from sitl_client import Client, quat_ned

from quadlink.errors import QuadlinkError
from sitl_mock import scenario
from sitl_mock.config import FleetConfig
from sitl_mock.fleet import Fleet
from sitl_mock.harness import free_base_port, running_fleet


def _px4(**kw: object):
    base = free_base_port(int(kw.get("n", 1)))  # type: ignore[arg-type]
    return base, running_fleet(FleetConfig(base_port=base, speedup=4.0, **{"ready_after_s": 0.0, **kw}))  # type: ignore[arg-type]


def test_takeoff_then_position_setpoints() -> None:
    base, fleet_cm = _px4()
    with fleet_cm:
        c = Client(f"udpin:127.0.0.1:{base}")
        c.wait("HEARTBEAT")
        assert c.arm() == 0
        assert c.command(22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) == 0  # NAV_TAKEOFF
        c.wait("STATUSTEXT", lambda m: "Takeoff complete" in m.text, timeout=10)
        c.pump(0.5)
        assert c.latest["LOCAL_POSITION_NED"].z == pytest.approx(-2.5, abs=0.25)  # MIS_TAKEOFF_ALT
        mask = 0b0000111111111000  # position only
        end = time.monotonic() + 2.5
        while time.monotonic() < end:
            c.conn.mav.set_position_target_local_ned_send(
                0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, 3.0, -2.0, -4.0, 0, 0, 0, 0, 0, 0, 0, 0
            )
            c.pump(0.05)
            if c.latest.get("HEARTBEAT") and c.latest["HEARTBEAT"].custom_mode != 6 << 16:
                c.conn.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
        p = c.latest["LOCAL_POSITION_NED"]
        assert (p.x, p.y, p.z) == pytest.approx((3.0, -2.0, -4.0), abs=0.3)
        c.close()


def test_torque_mode_and_body_rates() -> None:
    base, fleet_cm = _px4()
    with fleet_cm:
        c = Client(f"udpin:127.0.0.1:{base}")
        c.wait("HEARTBEAT")
        c.arm()

        def torque(roll: float, thrust: float) -> None:
            c.conn.mav.set_actuator_control_target_send(0, 0, 1, 1, [roll, 0, 0, thrust, 0, 0, 0, 0])

        for _ in range(30):
            torque(0.0, 0.55)
            c.pump(0.02)
        assert c.px4_mode(6) == 0
        for _ in range(10):
            torque(0.0, 0.55)
            c.pump(0.02)
        c.pump(0.05)
        rate0 = c.latest["ATTITUDE"].rollspeed
        for _ in range(5):
            torque(0.02, 0.55)  # a small positive roll torque spins it up roll-right
            c.pump(0.01)
        assert c.latest["ATTITUDE"].rollspeed > rate0 + 0.5
        # Body rates (attitude ignored): a yaw rate turns the vehicle.
        yaw0 = c.latest["ATTITUDE"].yaw
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            c.conn.mav.set_attitude_target_send(0, 1, 1, 0b10000000, [1, 0, 0, 0], 0.0, 0.0, 0.5, 0.55)
            c.pump(0.02)
        assert c.latest["ATTITUDE"].yaw > yaw0 + 0.3
        c.close()


def test_stock_companion_tracks_attitude_too() -> None:
    base, fleet_cm = _px4(companion="stock")
    with fleet_cm:
        c = Client(f"udpin:127.0.0.1:{base}")
        c.wait("HEARTBEAT")
        c.arm()
        q = quat_ned(math.radians(8), 0, 0)
        c.fly_for(q, 0.55, 2)
        assert c.px4_mode(6) == 0
        c.fly_for(q, 0.55, 4)
        assert c.latest["ATTITUDE"].roll == pytest.approx(math.radians(8), abs=0.03)
        c.close()


def test_many_origins_one_geodetic_frame() -> None:
    """Each vehicle's LOCAL_POSITION_NED starts at zero where it booted; GLOBAL_POSITION_INT
    and HOME_POSITION place them on one map, their spawn offsets apart."""
    spawn = np.array([[0.0, 0.0, 0.0], [10.0, 20.0, 0.0]])  # ENU: 10 m east, 20 m north
    base, fleet_cm = _px4(n=2, spawn_enu=spawn)
    with fleet_cm:
        a, b = Client(f"udpin:127.0.0.1:{base}", 1), Client(f"udpin:127.0.0.1:{base + 1}", 2)
        for c in (a, b):
            c.wait("HEARTBEAT")
            assert c.command(512, 242, timeout=30.0) == 0  # REQUEST_MESSAGE HOME_POSITION (a hang guard)
            c.pump(0.3)
            lp = c.latest["LOCAL_POSITION_NED"]
            assert (lp.x, lp.y, lp.z) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
        ga, gb = a.latest["GLOBAL_POSITION_INT"], b.latest["GLOBAL_POSITION_INT"]
        north = (gb.lat - ga.lat) * 1e-7 * math.pi / 180 * 6378137.0
        east = (gb.lon - ga.lon) * 1e-7 * math.pi / 180 * 6378137.0 * math.cos(math.radians(ga.lat * 1e-7))
        assert (north, east) == pytest.approx((20.0, 10.0), abs=0.05)
        hb = b.latest["HOME_POSITION"]
        assert (hb.latitude, hb.longitude) == (gb.lat, gb.lon)
        a.close()
        b.close()


def test_command_int_and_legacy_set_mode() -> None:
    base, fleet_cm = _px4()
    with fleet_cm as fleet:
        c = Client(f"udpin:127.0.0.1:{base}")
        c.wait("HEARTBEAT")
        c.conn.mav.command_int_send(1, 1, 0, 400, 0, 0, 1, 0, 0, 0, 0, 0, 0.0)
        assert c.wait("COMMAND_ACK", lambda m: m.command == 400).result == 0
        c.conn.mav.set_mode_send(1, 1, 4 << 16 | 6 << 24)  # legacy SET_MODE: AUTO.LAND
        c.wait("HEARTBEAT", lambda m: m.custom_mode == 4 << 16 | 6 << 24)
        assert fleet.autopilots[0].mode == "AUTO.LAND"
        c.close()


def test_scenario_file_places_the_paper_fleet(tmp_path: Path) -> None:
    f = tmp_path / "s.yaml"
    f.write_text(
        "fleet: paper\nnoise: {position_m: 0.01}\nfaults: 'loss=0.1'\n"
        "disturbances: {step_n: 2.0, pulse_m_s2: 10.0}\n"
    )
    kw = scenario.load(f, None)
    assert kw["n"] == 7 and kw["spawn_enu"][3] == pytest.approx([0.0, -6.0, 0.0], abs=1e-12)
    assert kw["faults_spec"] == "loss=0.1"
    assert kw["loads"].step_amp[0] == pytest.approx([2, 2, 2]) and not kw["loads"].step_amp[1:].any()
    assert kw["loads"].pulse_amp[1] == pytest.approx([10, 10, 0])  # a gust is horizontal by default
    for text, key in (
        ("colour: red\n", "colour"),
        ("vehicles: [{spawn_enu_m: [1, 2]}]\n", "vehicles[0].spawn_enu_m"),
        ("companion: pid\n", "companion"),
    ):
        f.write_text(text)
        with pytest.raises(QuadlinkError, match=re.escape(f"s.yaml: {key}: ")):
            scenario.load(f, None)


def test_falling_behind_is_reported() -> None:
    said: list[str] = []
    fleet = Fleet(
        FleetConfig(n=3, base_port=free_base_port(3), speedup=1e6, ready_after_s=0.0), log=said.append
    )
    try:
        fleet.run(lambda: False, duration_s=10.0)
    finally:
        fleet.close()
    assert any("falling behind" in s for s in said)
