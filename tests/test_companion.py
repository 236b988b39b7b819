"""``quadlink companion``: the attitude RISE beside one vehicle, as a MAVLink proxy.

The flights use real UDP sockets on 127.0.0.1, a real sitl_mock fleet (PX4 personality, in
TORQUE mode behind the companion), the companion in a background thread, and a pymavlink
client in the test's thread that acts as ``quadlink fly``: it streams SET_ATTITUDE_TARGET,
arms, switches modes and reads telemetry, all through the companion's listen side.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav
from sitl_client import PX4_OFFBOARD, Client, quat_ned

from quadlink.cli import build_parser
from quadlink.cli.companion import companion_config
from quadlink.companion.config import CompanionConfig
from quadlink.companion.law import (
    COMPANION_250HZ,
    COMPANION_TD_R,
    DEFAULT_INERTIA,
    DEFAULT_TORQUE_SCALE_RP,
    DEFAULT_TORQUE_SCALE_YAW,
    TorqueLaw,
    check_gains,
)
from quadlink.companion.loop import LEVEL_HOLD, TRACKING, Companion
from quadlink.control.gains import PAPER
from quadlink.control.stability import gains_stable
from quadlink.errors import QuadlinkError
from quadlink.mavlink.proxy import attitude_setpoint_of
from quadlink.plant.disturbances import Loads
from quadlink.plant.dynamics import GRAVITY, Airframe, plant_params
from sitl_mock.config import FleetConfig
from sitl_mock.harness import free_base_port, running_fleet
from sitl_mock.vehicle import TORQUE, CompanionGains, PositionGains, advance, new_state

J = np.array(DEFAULT_INERTIA)
SPEEDUP = 1.0  # the companion is a real-time loop: a loaded machine must not starve it at 2x
HOVER = 0.5  # PX4 personality: 0.5 holds the weight
PX4_LAND = 4 << 16 | 6 << 24
PX4_LOITER = 4 << 16 | 3 << 24
ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED


# ---------------------------------------------------------------------- gains against rate
def test_paper_gains_are_refused_at_250_hz_and_accepted_at_2_khz() -> None:
    with pytest.raises(QuadlinkError) as exc:
        check_gains("paper", PAPER.attitude, J, 250.0)
    text = str(exc.value)
    assert "\n" not in text
    assert "--gains paper" in text and "Ks 10/5/10" in text and "--rate 250 Hz" in text
    assert "--rate >= 1560 Hz" in text and "--gains companion-250hz" in text  # what would work
    check_gains("paper", PAPER.attitude, J, 2000.0)
    check_gains("paper", PAPER.attitude, J, 1560.0)  # the rate the message names works
    assert not gains_stable(PAPER.attitude, J, 1000.0)  # DESIGN.md s6: at the edge, refused


def test_companion_gains_hold_at_250_hz_for_lighter_and_heavier_vehicles() -> None:
    for scale in (0.7, 1.0, 1.5):
        assert gains_stable(COMPANION_250HZ, J * scale, 250.0), scale
        check_gains("companion-250hz", COMPANION_250HZ, J * scale, 250.0)


def test_companion_refuses_paper_gains_before_opening_a_link() -> None:
    cfg = CompanionConfig("udpin:127.0.0.1:1", "udpout:127.0.0.1:2", gains_name="paper")
    with pytest.raises(QuadlinkError, match="unstable at --rate 250 Hz"):
        Companion(cfg)


def _plant_step(
    gains: Any, td_r: float, inertia_scale: float, seconds: float = 3.0
) -> tuple[np.ndarray, np.ndarray]:
    """sitl_mock's plant and mixer in TORQUE mode under ``TorqueLaw`` at 250 Hz, every torque
    applied one tick late (the worst case a free-running link gives), for a 10-degree roll
    step at t = 0.5 s: roll [rad] and the normalized FRD commands (n, 3), tick by tick."""
    airframe = Airframe(inertia=tuple(float(j) * inertia_scale for j in Airframe().inertia))
    p = plant_params([airframe])
    s = new_state(np.array([[0.0, 0.0, 10.0]]), np.array([0.0]))
    s.ground_z[:] = -100.0
    s.landed[:] = 0.0
    s.mode[:] = TORQUE
    s.sp_thrust[:] = p.mass[0] * GRAVITY
    unused = CompanionGains(gains.lam, gains.sigma, gains.ks, gains.beta, td_r, np.ones(3), np.ones(3))
    pos = PositionGains(np.ones(3), np.ones(3), 0.6, 3.0)
    z = np.zeros((1, 3))
    loads = Loads(1e9, z, 0.0, z, np.zeros(0), 0.1, z, z.copy())
    scale = np.array([DEFAULT_TORQUE_SCALE_RP, DEFAULT_TORQUE_SCALE_RP, DEFAULT_TORQUE_SCALE_YAW])
    law = TorqueLaw(gains, td_r, scale)
    t, late, roll, sent = 0.0, np.zeros(3), [], []
    for _ in range(int(seconds * 250)):
        eta_d = np.array([math.radians(10.0) if t >= 0.5 else 0.0, 0.0, 0.0])
        controls, _ = law.step(t, eta_d, s.x[0, 6:9].copy(), s.x[0, 9:12].copy())
        # the wire: FRD normalized -> FLU N m, as sitl_mock's _actuator_target does
        s.sp_torque[0] = late
        late = np.array([controls[0], -controls[1], -controls[2]]) * scale
        t = advance(t, 8, 1.0 / 2000.0, s, unused, pos, p, loads)
        roll.append(float(s.x[0, 6]))
        sent.append(controls)
    return np.array(roll), np.array(sent)


def test_companion_gains_fly_a_roll_step_on_the_plant_at_250_hz_with_a_tick_of_delay() -> None:
    for scale in (0.7, 1.0, 1.5):
        roll, sent = _plant_step(COMPANION_250HZ, COMPANION_TD_R, scale)
        roll = np.degrees(roll)
        settled = roll[int(2.5 * 250) :]  # 2 s after the step
        # README: within 0.005 degree after 2 s (0.0018-0.0049 measured), 2 degrees of overshoot
        assert np.all(np.abs(settled - 10.0) < 0.01), (scale, settled.min(), settled.max())
        assert 11.0 < roll.max() < 13.0
        assert np.max(np.abs(sent[int(2.5 * 250) :])) < 0.01  # quiet rotors once settled


def test_paper_gains_at_250_hz_slam_the_rotors_from_limit_to_limit() -> None:
    _, sent = _plant_step(PAPER.attitude, PAPER.td_r, 1.0, seconds=1.5)
    # The sampled loop is unstable: only the torque limits bound it, in a limit cycle.
    tail = sent[-125:, 0]
    assert np.mean(np.abs(tail) >= 0.999) > 0.3 and tail.min() < -0.99 and tail.max() > 0.99


# ---------------------------------------------------------------------- the law and the wire
def _target(roll_deg: float, pitch_deg: float, yaw_deg: float, thrust: float = HOVER, mask: int = 7) -> Any:
    q = quat_ned(math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg))
    return mav.MAVLink_set_attitude_target_message(0, 1, 1, mask, q, 0.0, 0.0, 0.0, thrust)


def test_setpoint_parsing_refuses_what_the_law_cannot_track() -> None:
    sp = attitude_setpoint_of(_target(10.0, 0.0, 0.0, 0.7))
    assert sp is not None and sp.thrust == pytest.approx(0.7)
    # NED/FRD roll 10, yaw 0 (north) is ENU/FLU roll 10, yaw 90 degrees
    assert np.degrees(sp.euler_enu_flu) == pytest.approx([10.0, 0.0, 90.0], abs=1e-9)
    assert attitude_setpoint_of(_target(0, 0, 0, 1.2)) is None  # thrust beyond 0..1
    assert attitude_setpoint_of(_target(0, 0, 0, mask=0x80)) is None  # body rates only
    bad_q = mav.MAVLink_set_attitude_target_message(0, 1, 1, 7, [0.9, 0.0, 0.0, 0.0], 0, 0, 0, 0.5)
    assert attitude_setpoint_of(bad_q) is None
    kept = attitude_setpoint_of(_target(0, 0, 0, mask=7 | 0x40))
    assert kept is not None and kept.thrust is None  # throttle ignored: the last one is kept


@pytest.mark.parametrize(
    ("axis", "setpoint"), [(0, (5.0, 0.0, 0.0)), (1, (0.0, 5.0, 0.0)), (2, (0.0, 0.0, 5.0))]
)
def test_a_positive_ned_error_gives_a_positive_frd_torque(
    axis: int, setpoint: tuple[float, float, float]
) -> None:
    """Roll right, nose up, yaw clockwise (all positive in NED/FRD) need positive FRD torque:
    sitl_mock's and PX4's convention for SET_ACTUATOR_CONTROL_TARGET group 0."""
    sp = attitude_setpoint_of(_target(*setpoint))
    level = attitude_setpoint_of(_target(0.0, 0.0, 0.0))
    assert sp is not None and level is not None
    law = TorqueLaw(COMPANION_250HZ, COMPANION_TD_R, np.array([4.0, 4.0, 8.0]))
    zero = np.zeros(3)
    law.step(0.0, sp.euler_enu_flu, level.euler_enu_flu, zero)  # e2(0): no torque yet
    controls, _ = law.step(0.004, sp.euler_enu_flu, level.euler_enu_flu, zero)
    assert controls[axis] > 0.0
    assert np.all(np.abs(np.delete(controls, axis)) < 1e-9)


# ---------------------------------------------------------------------- the command line
def test_options_and_their_errors() -> None:
    parser = build_parser()
    args = parser.parse_args(
        ["companion", "--vehicle", "udpin:127.0.0.1:14540", "--listen", "udpout:127.0.0.1:14541"]
    )
    cfg = companion_config(args)
    assert cfg.rate_hz == 250.0 and cfg.gains_name == "companion-250hz" and cfg.loss_action == "land"
    assert cfg.torque_scale_rp == pytest.approx(4.0, rel=1e-4)  # sitl_mock's 2 x 0.2 m x 10 N
    assert cfg.torque_scale_yaw == pytest.approx(8.267, rel=1e-3)
    assert cfg.inertia == pytest.approx(DEFAULT_INERTIA)
    for extra, option in [
        (["--rate", "100"], "--rate"),
        (["--hover-throttle", "1.5"], "--hover-throttle"),
        (["--loss-timeout", "0"], "--loss-timeout"),
        (["--inertia", "0.01,0.01"], "--inertia"),
        (["--gains", "paper"], "--gains paper"),
    ]:
        bad = parser.parse_args(
            ["companion", *["--vehicle", "udpin:127.0.0.1:1", "--listen", "udpout:127.0.0.1:2"], *extra]
        )
        with pytest.raises(QuadlinkError, match=option):
            bad.func(bad)
    bad_url = parser.parse_args(["companion", "--vehicle", "udp:nowhere", "--listen", "udpout:127.0.0.1:2"])
    with pytest.raises(QuadlinkError, match="udp:nowhere"):
        bad_url.func(bad_url)


# ---------------------------------------------------------------------- flights
def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Flight:
    """A client flying through the companion, with the fleet's clock to pace itself."""

    fleet: Any
    companion: Companion
    client: Client
    attitude: list[tuple[float, float, float, float]] = field(default_factory=list)  # t, roll, pitch, yaw
    quaternion_stamps: list[int] = field(default_factory=list)
    heartbeats: list[tuple[float, int, int]] = field(default_factory=list)  # t, base_mode, custom_mode

    @property
    def t(self) -> float:
        """The vehicle's time [s]."""
        return float(self.fleet.t)

    def pump(self, seconds: float) -> None:
        """Read what the client gets for ``seconds`` of wall time."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            m = self.client.conn.recv_match(blocking=left > 0, timeout=max(0.0, min(left, 0.005)))
            if m is None:
                if left <= 0:
                    return
                continue
            if m.get_srcSystem() != 1:
                continue
            kind = m.get_type()
            if kind == "ATTITUDE":
                self.attitude.append((m.time_boot_ms / 1000.0, m.roll, m.pitch, m.yaw))
            elif kind == "ATTITUDE_QUATERNION":
                self.quaternion_stamps.append(int(m.time_boot_ms))
            elif kind == "HEARTBEAT":
                self.heartbeats.append((self.t, int(m.base_mode), int(m.custom_mode)))

    def stream(self, q: list[float], thrust: float, until_t: float, hz: float = 50.0) -> None:
        """SET_ATTITUDE_TARGET at ``hz`` (vehicle time) until the vehicle's clock reads until_t."""
        while self.t < until_t:
            self.client.attitude(q, thrust)
            self.pump(1.0 / hz / SPEEDUP)

    def idle(self, until_t: float) -> None:
        while self.t < until_t:
            self.pump(0.01)

    def wait_heartbeat(self, cond: Any, timeout_t: float) -> tuple[float, int, int]:
        """The first HEARTBEAT (from now) meeting cond, before the vehicle's clock reads timeout_t."""
        start = len(self.heartbeats)
        while self.t < timeout_t:
            self.pump(0.01)
            for hb in self.heartbeats[start:]:
                if cond(hb):
                    return hb
        raise AssertionError(f"no such HEARTBEAT by t = {timeout_t:.1f} s: {self.heartbeats[start:]}")

    def window(self, t0: float, t1: float) -> np.ndarray:
        a = np.array([x for x in self.attitude if t0 <= x[0] <= t1])
        assert len(a) >= 5, f"no ATTITUDE between {t0:.2f} and {t1:.2f} s"
        return np.degrees(a[:, 1:])

    def take_off(self, height_m: float = 2.0) -> None:
        """Stream, arm, OFFBOARD, then climb about height_m and stop climbing."""
        level = quat_ned(0.0, 0.0, 0.0)
        self.stream(level, HOVER, self.t + 1.5)  # PX4: setpoints streaming > 1 s before OFFBOARD
        assert self.client.arm() == 0
        assert self.client.px4_mode(*PX4_OFFBOARD) == 0
        # +-20 % of the weight: 1.96 m/s^2 up for T, then as much down: height = a T^2.
        burn = math.sqrt(height_m / (0.2 * GRAVITY))
        t0 = self.t
        self.stream(level, HOVER * 1.2, t0 + burn)
        self.stream(level, HOVER * 0.8, t0 + 2.0 * burn)
        self.stream(level, HOVER, t0 + 2.0 * burn + 0.3)


@pytest.fixture
def flight(request: pytest.FixtureRequest) -> Iterator[Flight]:
    loss_action = getattr(request, "param", "land")
    base = free_base_port(1)
    client_port = _free_udp_port()
    with running_fleet(
        FleetConfig(n=1, personality="px4", base_port=base, speedup=SPEEDUP, ready_after_s=0.0)
    ) as fleet:
        cfg = CompanionConfig(
            vehicle_url=f"udpin:127.0.0.1:{base}",  # sitl_mock PX4 vehicle 0 sends to base + 0
            listen_url=f"udpout:127.0.0.1:{client_port}",  # the client listens, as fly does for PX4
            loss_action=loss_action,
            quiet=True,
        )
        logs: list[str] = []
        companion = Companion(cfg, log=logs.append)
        stop = threading.Event()
        errors: list[BaseException] = []

        def run() -> None:
            try:
                companion.run(stop.is_set)
            except BaseException as exc:  # surfaced below
                errors.append(exc)

        thread = threading.Thread(target=run, name="companion", daemon=True)
        thread.start()
        client = Client(f"udpin:127.0.0.1:{client_port}")
        try:
            client.wait("HEARTBEAT", timeout=10.0)  # the vehicle's, forwarded by the companion
            yield Flight(fleet, companion, client)
        finally:
            stop.set()
            thread.join(timeout=5.0)
            client.close()
            print("\n".join(logs))
        assert not thread.is_alive(), "the companion did not stop"
        if errors:
            raise errors[0]


def test_companion_flies_the_vehicle_in_torque_mode_then_levels_and_lands_it(flight: Flight) -> None:
    c, fleet, comp = flight.client, flight.fleet, flight.companion
    # Parameters and commands go through the proxy, and the client's slower stream request does
    # not slow the loop: the client gets its 50 Hz, the loop keeps its 250 Hz.
    c.conn.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T").param_value == 1.0
    assert c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 20_000) == 0

    flight.take_off(2.0)
    assert fleet.state.mode[0] == TORQUE  # the vehicle flies the companion's torque
    assert fleet.state.x[0, 2] > 1.5
    assert comp.phase == TRACKING and comp.rate_hz() == pytest.approx(250.0, rel=0.02)
    stamps = [s for s in flight.quaternion_stamps if s >= (flight.t - 1.0) * 1000.0]
    assert 40 <= len(stamps) <= 60  # about 50 a second of vehicle time, as the client asked

    # A 10-degree roll step (thrust raised to hold the height while tilted).
    t_step = flight.t
    flight.stream(quat_ned(math.radians(10.0), 0.0, 0.0), HOVER / math.cos(math.radians(10.0)), t_step + 3.0)
    after = flight.window(t_step + 2.0, t_step + 3.0)  # roll, pitch, yaw [deg], 2-3 s after the step
    assert np.all(np.abs(after[:, 0] - 10.0) < 2.0), (after[:, 0].min(), after[:, 0].max())
    assert np.all(np.abs(after[:, 1]) < 1.0) and np.all(np.abs(after[:, 2]) < 1.0)
    assert fleet.state.mode[0] == TORQUE

    # A short gap: levelled after --loss-timeout, back to tracking (integrators reset) when
    # the stream resumes before --hold-s is over, still in OFFBOARD under torque.
    t_gap = flight.t
    flight.idle(t_gap + 0.8)
    assert comp.phase == LEVEL_HOLD
    flight.stream(quat_ned(0.0, 0.0, 0.0), HOVER, flight.t + 1.0)
    assert comp.phase == TRACKING and comp.restarts >= 1
    assert fleet.state.mode[0] == TORQUE

    # The stream stops for good: level at once, hover for --hold-s, then land.
    flight.stream(
        quat_ned(math.radians(10.0), 0.0, 0.0), HOVER / math.cos(math.radians(10.0)), flight.t + 1.5
    )
    t_stop = flight.t
    flight.idle(t_stop + 1.4)
    assert comp.phase == LEVEL_HOLD and fleet.state.mode[0] == TORQUE
    # Levelled from 10 degrees once the 0.5 s loss timeout is over (the differentiator, r = 1,
    # takes 0.84 s over 10 degrees: about -2 degrees at 0.5 s in, -1 at 0.7 s, -0.1 at 0.9 s).
    held = flight.window(t_stop + 1.2, t_stop + 1.42)  # before the hold ends at 1.5 s
    assert np.all(np.abs(held[:, :2]) < 1.5), (held[:, 0].min(), held[:, 0].max())
    t_land, _, _ = flight.wait_heartbeat(lambda hb: hb[2] == PX4_LAND, t_stop + 4.0)
    assert t_land >= t_stop + 0.5 + 1.0  # not before the loss timeout and the hold
    flight.wait_heartbeat(lambda hb: not hb[1] & ARMED, t_land + 15.0)  # landed and disarmed
    assert fleet.state.landed[0] == 1.0 and fleet.state.crashed[0] == 0.0


@pytest.mark.parametrize("flight", ["hold"], indirect=True)
def test_loss_action_hold_puts_a_px4_vehicle_in_auto_loiter(flight: Flight) -> None:
    flight.take_off(1.0)
    assert flight.fleet.state.mode[0] == TORQUE
    t_stop = flight.t
    t_hold, _, _ = flight.wait_heartbeat(lambda hb: hb[2] == PX4_LOITER, t_stop + 4.0)
    assert t_hold >= t_stop + 1.5
    assert flight.fleet.state.x[0, 2] > 0.5  # holding in the air, not landing
    assert flight.fleet.autopilots[0].mode == "AUTO.LOITER"
