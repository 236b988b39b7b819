"""A PX4-personality vehicle driven by a plain pymavlink client over real UDP."""

import math
import time
from collections.abc import Iterator

import pytest
from sitl_client import PX4_LOITER, PX4_OFFBOARD, Client, quat_ned

from sitl_mock.config import FleetConfig
from sitl_mock.harness import free_base_port, running_fleet

HOVER = 0.5  # MPC_THR_HOVER


@pytest.fixture
def px4() -> Iterator[tuple[object, Client]]:
    base = free_base_port(1)
    with running_fleet(FleetConfig(n=1, base_port=base, speedup=4.0, ready_after_s=0.0)) as fleet:
        client = Client(f"udpin:127.0.0.1:{base}")
        client.wait("HEARTBEAT")
        yield fleet, client
        client.close()


def _offboard(c: Client, q: list[float], thrust: float) -> None:
    assert c.arm() == 0
    c.fly_for(q, thrust, 2)
    assert c.px4_mode(*PX4_OFFBOARD) == 0


def test_heartbeat_identifies_a_px4_quadrotor(px4) -> None:
    _, c = px4
    hb = c.wait("HEARTBEAT")
    assert hb.type == 2 and hb.autopilot == 12
    assert hb.base_mode & 1  # custom mode enabled
    assert hb.custom_mode == 4 << 16 | 3 << 24  # boots in AUTO.LOITER
    assert c.command(512, 148) == 0  # REQUEST_MESSAGE AUTOPILOT_VERSION
    assert c.wait("AUTOPILOT_VERSION").capabilities & 8192  # MAVLink 2
    assert c.command(12345) == 3  # anything else: MAV_RESULT_UNSUPPORTED


def test_offboard_is_denied_without_a_setpoint_stream(px4) -> None:
    _, c = px4
    assert c.arm() == 0
    assert c.px4_mode(*PX4_OFFBOARD) == 2  # DENIED
    c.fly_for(quat_ned(0, 0, 0), HOVER, 6)  # >2 Hz for >1 s of the vehicle's time
    assert c.px4_mode(*PX4_OFFBOARD) == 0


def test_climbs_and_local_z_falls(px4) -> None:
    _, c = px4
    _offboard(c, quat_ned(0, 0, 0), 0.6)
    c.fly_for(quat_ned(0, 0, 0), 0.6, 4)
    pos = c.latest["LOCAL_POSITION_NED"]
    assert pos.z < -1.0 and pos.vz < -0.5  # NED: up is negative z
    g = c.latest["GLOBAL_POSITION_INT"]
    assert g.relative_alt > 500  # mm


@pytest.mark.parametrize(("roll", "pitch", "axis", "sign"), [(10, 0, "vy", 1), (0, -10, "vx", 1)])
def test_tilt_accelerates_the_right_way(px4, roll: float, pitch: float, axis: str, sign: int) -> None:
    """Facing north (NED yaw 0): roll right tips thrust east (+y), nose down goes north (+x)."""
    _, c = px4
    thrust = HOVER / math.cos(math.radians(10)) + 0.05
    q = quat_ned(math.radians(roll), math.radians(pitch), 0.0)
    _offboard(c, q, thrust)
    c.fly_for(q, thrust, 4)
    pos = c.latest["LOCAL_POSITION_NED"]
    other = "vx" if axis == "vy" else "vy"
    assert sign * getattr(pos, axis) > 1.0
    assert abs(getattr(pos, other)) < 0.2 * abs(getattr(pos, axis))
    att = c.latest["ATTITUDE"]
    assert att.roll == pytest.approx(math.radians(roll), abs=0.02)
    assert att.pitch == pytest.approx(math.radians(pitch), abs=0.02)


def test_yaw_ninety_faces_east(px4) -> None:
    _, c = px4
    q = quat_ned(0, 0, math.radians(90))
    _offboard(c, q, HOVER + 0.05)
    c.fly_for(q, HOVER + 0.05, 6)
    assert c.latest["ATTITUDE"].yaw == pytest.approx(math.pi / 2, abs=0.02)
    assert c.latest["GLOBAL_POSITION_INT"].hdg == pytest.approx(9000, abs=150)


def test_offboard_loss_holds_then_land_disarms(px4) -> None:
    _fleet, c = px4
    _offboard(c, quat_ned(0, 0, 0), 0.6)
    c.fly_for(quat_ned(0, 0, 0), 0.6, 2.4)
    c.wait("STATUSTEXT", lambda m: "offboard lost" in m.text, timeout=5)  # COM_OF_LOSS_T = 1 s
    hb = c.wait("HEARTBEAT", lambda m: m.custom_mode == PX4_LOITER[0] << 16 | PX4_LOITER[1] << 24)
    assert hb.base_mode & 128  # still armed, holding
    c.pump(1.5)  # the hold point is where the failsafe caught it: overshoot, then settle
    z_hold = c.latest["LOCAL_POSITION_NED"].z
    c.pump(1.0)
    assert c.latest["LOCAL_POSITION_NED"].z == pytest.approx(z_hold, abs=0.1)
    assert abs(c.latest["LOCAL_POSITION_NED"].vz) < 0.1
    assert c.command(21) == 0  # NAV_LAND
    c.wait("STATUSTEXT", lambda m: "disarmed" in m.text, timeout=20)
    c.pump(0.5)
    assert not c.latest["HEARTBEAT"].base_mode & 128
    assert c.latest["EXTENDED_SYS_STATE"].landed_state == 1  # on the ground
    assert c.latest["LOCAL_POSITION_NED"].z == pytest.approx(0.0, abs=0.01)


def test_offboard_loss_action_land(px4) -> None:
    _, c = px4
    assert c.param_set("COM_OBL_RC_ACT", 4, px4_int=True) == 4  # an INT32, bytewise as PX4 has it
    _offboard(c, quat_ned(0, 0, 0), 0.6)
    c.fly_for(quat_ned(0, 0, 0), 0.6, 2)
    c.wait("HEARTBEAT", lambda m: m.custom_mode == 4 << 16 | 6 << 24, timeout=5)  # AUTO.LAND
    c.wait("STATUSTEXT", lambda m: "disarmed" in m.text, timeout=20)


def test_parameters_and_message_intervals(px4) -> None:
    _, c = px4
    c.conn.mav.param_request_list_send(1, 1)
    first = c.wait("PARAM_VALUE")
    got = {first.param_index: first.param_id}
    while len(got) < first.param_count:
        m = c.wait("PARAM_VALUE")
        got[m.param_index] = m.param_id
    assert sorted(got) == list(range(first.param_count))
    assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_THR_HOVER", "MAV_SYS_ID"} <= set(got.values())
    c.conn.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T").param_value == 1.0
    assert c.command(511, 31, 4000) == 0  # ATTITUDE_QUATERNION at 250 Hz
    assert c.command(511, 31, 1000) == 2  # 1 kHz: refused
    assert c.command(511, 31, 1e10) == 2  # nonsense: refused, not fatal
    assert c.command(511, 31, math.nan) == 2
    c.wait("HEARTBEAT")  # still alive


def test_offboard_rule_short_and_fast_streams(px4) -> None:
    _, c = px4
    assert c.arm() == 0
    c.pump(0.1)
    start = c.latest["LOCAL_POSITION_NED"].time_boot_ms
    while c.latest["LOCAL_POSITION_NED"].time_boot_ms - start < 500:  # half a simulated second
        c.attitude(quat_ned(0, 0, 0), HOVER)
        c.pump(0.01)
    assert c.px4_mode(*PX4_OFFBOARD) == 2  # not yet more than a second
    c.fly_for(quat_ned(0, 0, 0), HOVER, 2, rate_hz=250.0)  # a fast stream (1 kHz simulated)
    assert c.px4_mode(*PX4_OFFBOARD) == 0


def test_disarm_in_the_air_needs_the_force_code(px4) -> None:
    _, c = px4
    _offboard(c, quat_ned(0, 0, 0), 0.6)
    c.fly_for(quat_ned(0, 0, 0), 0.6, 1.2)
    assert c.arm(False) == 2  # DENIED while flying
    assert c.command(400, 0, 21196) == 0  # forced: the vehicle drops


def test_stream_rates_default_and_requested(px4) -> None:
    _, c = px4

    def rate(kind: str, seconds: float = 1.0) -> float:
        c.pump(0.2)
        stamps = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            m = c.conn.recv_match(type=kind, blocking=True, timeout=0.1)
            if m is not None:
                stamps.append(m.time_boot_ms if hasattr(m, "time_boot_ms") else m._timestamp)
        return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0)

    assert rate("ATTITUDE_QUATERNION") == pytest.approx(50.0, rel=0.05)
    assert c.command(511, 31, 4000) == 0  # 250 Hz
    assert rate("ATTITUDE_QUATERNION") == pytest.approx(250.0, rel=0.05)
    assert c.command(511, 31, -1) == 0  # off
    c.pump(0.3)
    c.latest.pop("ATTITUDE_QUATERNION", None)
    c.pump(0.3)
    assert "ATTITUDE_QUATERNION" not in c.latest
