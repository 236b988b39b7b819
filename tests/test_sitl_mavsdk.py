"""MAVSDK (the 4.x native binding) flies sitl_mock exactly as it flies PX4 SITL."""

import threading
import time
from collections.abc import Callable, Iterator

import pytest
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import Attitude, Offboard
from mavsdk.plugins.telemetry import Telemetry
from sitl_client import Client

from sitl_mock.config import FleetConfig
from sitl_mock.harness import free_base_port, running_fleet


def _until(cond: Callable[[], bool], timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def sdk() -> Iterator[Mavsdk]:
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    yield m
    m.destroy()


def _fly(system: object) -> None:
    tel, act, off = Telemetry(system), Action(system), Offboard(system)
    _until(lambda: tel.position_velocity_ned().position.down_m == 0.0, 5, "position telemetry")
    # MAVSDK reports NaN until the first ATTITUDE_QUATERNION has arrived.
    _until(lambda: tel.attitude_quaternion().w == tel.attitude_quaternion().w, 5, "attitude telemetry")
    q = tel.attitude_quaternion()
    assert abs(q.w - 1.0) < 1e-6  # level, facing north: the identity NED -> FRD
    act.arm()
    _until(tel.armed, 5, "armed")
    off.set_attitude(Attitude(0.0, 0.0, 0.0, 0.6))
    time.sleep(1.2)  # PX4 wants the setpoint stream for more than a second first
    off.start()
    assert off.is_active()
    _until(lambda: tel.position_velocity_ned().position.down_m < -2.0, 10, "a climb")
    assert tel.position_velocity_ned().velocity.down_m_s < -0.5
    off.stop()
    act.land()
    _until(lambda: not tel.armed(), 40, "landed and disarmed")
    assert tel.position_velocity_ned().position.down_m == pytest.approx(0.0, abs=0.01)


def test_mavsdk_flies_one_vehicle(sdk: Mavsdk) -> None:
    base = free_base_port(1)
    with running_fleet(FleetConfig(n=1, base_port=base, speedup=3.0, ready_after_s=0.0)):
        assert int(sdk.add_any_connection(f"udpin://127.0.0.1:{base}")) == 0
        system = sdk.first_autopilot(10.0)
        assert system is not None and system.get_system_id() == 1
        _fly(system)


def test_mavsdk_two_vehicles_on_one_connection(sdk: Mavsdk) -> None:
    """Every instance also sends to the ground-station port (14550 in PX4 SITL, base + 10
    here); MAVSDK sends each vehicle's setpoints to every remote and the vehicles drop what
    is addressed to another system."""
    base = free_base_port(2)
    with running_fleet(FleetConfig(n=2, base_port=base, speedup=3.0, ready_after_s=0.0)) as fleet:
        assert int(sdk.add_any_connection(f"udpin://127.0.0.1:{base + 10}")) == 0
        _until(lambda: len(sdk.get_systems()) == 2, 10, "two systems")
        systems = sorted(sdk.get_systems(), key=lambda s: s.get_system_id())
        assert [s.get_system_id() for s in systems] == [1, 2]
        # Vehicle 1's own reports over the whole flight, not its state at one moment after it
        # (it could have armed, flown and disarmed in between): a listener on its API port.
        listener = Client(f"udpin:127.0.0.1:{base}", sysid=1)
        seen: list[tuple[int, float]] = []  # (armed flag, NED z) of every report of vehicle 1
        stop = threading.Event()

        def watch() -> None:
            while not stop.is_set():
                m = listener.conn.recv_match(
                    type=["HEARTBEAT", "LOCAL_POSITION_NED"], blocking=True, timeout=0.1
                )
                if m is not None and m.get_srcSystem() == 1:
                    armed = m.base_mode & 128 if m.get_type() == "HEARTBEAT" else 0
                    seen.append((armed, m.z if m.get_type() == "LOCAL_POSITION_NED" else 0.0))

        thread = threading.Thread(target=watch, daemon=True)
        thread.start()
        try:
            _fly(systems[1])
        finally:
            stop.set()
            thread.join(5)
            listener.close()
        assert len(seen) > 50  # it reported all along (the check below could not pass empty)
        assert not any(armed for armed, _ in seen)  # vehicle 1 never armed
        assert all(z == 0.0 for _, z in seen)  # and never moved
        assert fleet.autopilots[0].armed is False
        assert fleet.links[0].counters.not_for_us > 0  # it saw vehicle 2's commands and dropped them
