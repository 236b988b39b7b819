"""An ArduPilot-personality vehicle over TCP, driven as a pymavlink script drives Copter."""

from collections.abc import Iterator

import pytest
from sitl_client import Client, quat_ned

from sitl_mock.config import FleetConfig
from sitl_mock.harness import free_base_port, running_fleet

GUIDED, LAND = 4, 9
LEVEL = quat_ned(0, 0, 0)


@pytest.fixture
def copter(request: pytest.FixtureRequest) -> Iterator[Client]:
    attitude = getattr(request, "param", "autopilot")
    base = free_base_port(1, "ardupilot")
    cfg = FleetConfig(
        n=1, personality="ardupilot", base_port=base, speedup=4.0, ready_after_s=0.0, attitude=attitude
    )
    with running_fleet(cfg):
        client = Client(f"tcp:127.0.0.1:{base}")
        hb = client.wait("HEARTBEAT")
        assert hb.autopilot == 3  # MAV_AUTOPILOT_ARDUPILOTMEGA
        yield client
        client.close()


def test_guided_attitude_flight_with_guid_options_8(copter: Client) -> None:
    c = copter
    assert c.ap_mode(GUIDED) == 0
    assert c.wait("HEARTBEAT", lambda m: m.custom_mode == GUIDED).custom_mode == GUIDED
    assert c.param_set("GUID_OPTIONS", 8) == 8
    assert c.arm() == 0
    c.fly_for(LEVEL, 0.4, 4)  # throttle 0.4 > real hover 0.36: climbs
    pos = c.latest["LOCAL_POSITION_NED"]
    assert pos.z < -1.0 and pos.vz < -0.5
    assert c.ap_mode(LAND) == 0
    c.wait("STATUSTEXT", lambda m: "disarmed" in m.text, timeout=30)
    c.pump(0.3)
    assert not c.latest["HEARTBEAT"].base_mode & 128
    assert c.latest["LOCAL_POSITION_NED"].z == pytest.approx(0.0, abs=0.01)


@pytest.mark.parametrize("copter", ["companion"], indirect=True)
def test_hover_throttle_is_not_what_the_parameter_says(copter: Client) -> None:
    """The companion path's thrust, linear through the real hover (the autopilot path's own
    curve is tests/test_sitl_autopilot.py's)."""
    c = copter
    c.conn.mav.param_request_read_send(1, 1, b"MOT_THST_HOVER", -1)
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "MOT_THST_HOVER").param_value == pytest.approx(0.39)
    c.ap_mode(GUIDED)
    c.param_set("GUID_OPTIONS", 8)
    c.arm()
    c.fly_for(LEVEL, 0.42, 2)  # get off the ground

    def accel(throttle: float) -> float:
        c.fly_for(LEVEL, throttle, 1.2)
        a = c.latest["LOCAL_POSITION_NED"]
        c.fly_for(LEVEL, throttle, 2)
        b = c.latest["LOCAL_POSITION_NED"]
        return (b.vz - a.vz) / ((b.time_boot_ms - a.time_boot_ms) / 1000.0)

    # Vertical acceleration (NED, up is negative): the parameter's 0.39 climbs, 0.36 holds.
    assert accel(0.39) == pytest.approx(-(0.39 / 0.36 - 1.0) * 9.81, abs=0.1)
    assert accel(0.36) == pytest.approx(0.0, abs=0.1)


def test_default_thrust_is_a_climb_rate(copter: Client) -> None:
    c = copter
    c.ap_mode(GUIDED)
    assert c.arm() == 0
    c.fly_for(LEVEL, 0.75, 8)  # 0.75 climbs at 1.25 m/s
    assert c.latest["LOCAL_POSITION_NED"].vz == pytest.approx(-1.25, abs=0.1)
    c.fly_for(LEVEL, 0.5, 6)  # 0.5 holds altitude
    assert c.latest["LOCAL_POSITION_NED"].vz == pytest.approx(0.0, abs=0.1)


def test_guid_timeout_levels_and_holds(copter: Client) -> None:
    c = copter
    c.ap_mode(GUIDED)
    c.param_set("GUID_OPTIONS", 8)
    c.arm()
    c.fly_for(LEVEL, 0.40, 1.6)
    tilted = quat_ned(0.2, 0.0, 0.0)
    c.fly_for(tilted, 0.37, 1.2)
    c.wait("STATUSTEXT", lambda m: "timeout" in m.text, timeout=5)  # GUID_TIMEOUT = 3 s
    c.pump(2.5)
    att = c.latest["ATTITUDE"]
    assert abs(att.roll) < 0.03 and abs(att.pitch) < 0.03
    assert abs(c.latest["LOCAL_POSITION_NED"].vz) < 0.2
    assert c.latest["HEARTBEAT"].base_mode & 128


def test_guided_resumes_after_the_timeout(copter: Client) -> None:
    c = copter
    c.ap_mode(GUIDED)
    c.param_set("GUID_OPTIONS", 8)
    c.arm()
    c.fly_for(LEVEL, 0.40, 1.6)
    c.wait("STATUSTEXT", lambda m: "timeout" in m.text, timeout=5)
    c.fly_for(quat_ned(0.15, 0.0, 0.0), 0.37, 2)  # the next target is flown again
    assert c.latest["ATTITUDE"].roll == pytest.approx(0.15, abs=0.03)
