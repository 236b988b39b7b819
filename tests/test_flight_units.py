"""The flight side's small parts: codec, thrust profile, prediction, flight log, config."""

from __future__ import annotations

import math
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from quadlink.config.flyable import check_flyable
from quadlink.config.scenario import load_scenario
from quadlink.errors import QuadlinkError
from quadlink.fly.checks import formation_checks
from quadlink.fly.control import Kinematics, commanded_accel
from quadlink.logs.tlog_writer import TlogWriter
from quadlink.mavlink import codec
from quadlink.model import frames
from tests.flyhelp import ROOT, formation_config


def test_attitude_target_round_trip_through_real_encoding() -> None:
    msg = codec.attitude_target(3, 12340, np.array([0.2, -0.1, 1.3]), 0.42)
    wire = msg.pack(mav.MAVLink(None, srcSystem=255, srcComponent=191))
    back = mav.MAVLink(None).decode(bytearray(wire))
    assert back.target_system == 3 and back.time_boot_ms == 12340 and back.type_mask == 0b111
    eta = frames.euler_enu_flu_of_q_ned_frd(np.array(back.q))
    assert np.allclose(eta, [0.2, -0.1, 1.3], atol=1e-6) and math.isclose(back.thrust, 0.42, rel_tol=1e-6)


def test_telemetry_decodes_to_enu() -> None:
    enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    lpn = mav.MAVLink(None).decode(
        bytearray(mav.MAVLink_local_position_ned_message(5, 1, 2, -3, 0.1, 0.2, -0.3).pack(enc))
    )
    p = codec.position_of(lpn)
    assert np.allclose(p.pos_local_enu, [2, 1, 3]) and np.allclose(p.vel_enu, [0.2, 0.1, 0.3], atol=1e-7)
    q = frames.q_ned_frd_of_euler_enu_flu(0.1, 0.2, 0.3)
    aq = mav.MAVLink_attitude_quaternion_message(5, *q, 0.0, 0.0, 0.4, [0, 0, 0, 0])
    a = codec.attitude_of(mav.MAVLink(None).decode(bytearray(aq.pack(enc))))
    assert a is not None and np.allclose(a.euler_enu_flu, [0.1, 0.2, 0.3], atol=1e-6)
    assert a.euler_rates[2] < 0  # FRD yaw rate > 0 turns clockwise: ENU yaw decreases
    bad = mav.MAVLink_attitude_quaternion_message(5, 0, 0, 0, 0, 0, 0, 0, [0, 0, 0, 0])
    assert codec.attitude_of(mav.MAVLink(None).decode(bytearray(bad.pack(enc)))) is None


def test_thrust_profile_is_linear_through_hover() -> None:
    p = codec.ThrustProfile(hover_throttle=0.36, weight_n=6.3765)
    assert math.isclose(p.normalized(6.3765), 0.36)
    assert p.normalized(100.0) == 1.0 and p.normalized(-1.0) == 0.0
    assert math.isclose(p.max_thrust_n, 6.3765 / 0.36)


def test_prediction_follows_the_setpoints_that_will_act() -> None:
    k = Kinematics(1.0, np.zeros(3), np.array([1.0, 0.0, 0.0]), 0.0, 0.1, np.array([0.0, 0.0, 9.0]))
    assert k.predicted(1.0) is k
    held = k.predicted(1.1)
    assert np.allclose(held.pos, [0.1, 0.0, 0.5 * 9.0 * 0.01]) and math.isclose(held.yaw, 0.01)
    # from 1.0 to 1.05 the setpoint acting since 0.98 (a = +2 x), then from 1.05 one of a = -2 x
    sched = [(0.98, np.array([2.0, 0.0, 0.0])), (1.05, np.array([-2.0, 0.0, 0.0]))]
    p = k.predicted(1.1, sched)
    v_mid = 1.0 + 2.0 * 0.05
    x_mid = 0.05 + 0.5 * 2.0 * 0.05**2
    assert np.allclose(p.vel, [v_mid - 2.0 * 0.05, 0, 0])
    assert np.allclose(p.pos, [x_mid + v_mid * 0.05 - 0.5 * 2.0 * 0.05**2, 0, 0])
    assert np.allclose(k.predicted(9.0).pos, k.predicted(1.25).pos)  # bounded horizon


def test_commanded_accel_inverts_the_inverter() -> None:
    hover = 0.65 * 9.81
    assert np.allclose(commanded_accel(np.array([0.0, 0.0, 0.3]), hover, hover), 0.0, atol=1e-12)
    a = commanded_accel(np.array([0.0, 0.2, 0.0]), hover / math.cos(0.2), hover)
    assert a[0] > 0 and abs(a[2]) < 1e-9  # pitch up (ENU/FLU) tilts thrust towards +x


def test_tlog_records_are_stamped_and_flushed(tmp_path: Path) -> None:
    w = TlogWriter(tmp_path / "f.tlog")
    msg = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
    data = msg.pack(mav.MAVLink(None, srcSystem=1, srcComponent=1))
    w.write(data, t_unix_s=1700000000.123456)
    raw = (tmp_path / "f.tlog").read_bytes()  # before close: nothing is held in a buffer
    assert raw[:8] == struct.pack(">Q", 1700000000123456) and raw[8:] == data
    w.close()
    log = mavutil.mavlink_connection(str(tmp_path / "f.tlog"), dialect="ardupilotmega")
    m = log.recv_match()
    assert m.get_type() == "HEARTBEAT" and math.isclose(log.timestamp, 1700000000.123456, abs_tol=1e-5)


def test_the_shipped_flight_configs_check(tmp_path: Path) -> None:
    for name in ("formation.yaml", "px4-sitl.yaml", "ardupilot-sitl.yaml"):
        proc = subprocess.run(
            [sys.executable, "-m", "quadlink", "check", "--config", str(ROOT / "configs" / name)],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 0, proc.stderr
        assert ": OK:" in proc.stdout


@pytest.mark.parametrize(
    ("edits", "expected"),
    [
        ({"rates": {"outer_hz": 500}}, "rates.outer_hz: expected at most 250 Hz when flown"),
        ({"gains": {"formation": {"mu": [-1, 26, 13]}}}, "gains.formation.mu: expected 3 numbers > 0"),
        ({"sim": {"personality": "inav"}}, "sim.personality: expected one of px4, ardupilot"),
        ({"sim": {"faults": "loss=2"}}, "sim.faults: loss=2: expected a probability"),
        ({"flight": {"start": "air"}}, "flight.start: expected one of ground, takeoff"),
        ({"failsafe": {"leader_lost": "panic"}}, "failsafe.leader_lost: expected one of"),
        ({"timeouts": {"telemetry_s": -1}}, "timeouts.telemetry_s: expected a number > 0"),
        ({"limits": {"geofence_enu_m": {"min": [0, 0, 0], "max": [1, 1, -1]}}}, "limits.geofence_enu_m.max"),
        ({"world": {"frame": "offsets", "origin": {"lat_deg": 99, "lon_deg": 0}}}, "world.origin"),
        ({"logging": {"colour": True}}, "logging.colour: unknown key"),
        ({"vehicles": [{"name": "a", "role": "leader", "url": "udpin:127.0.0.1:1"}]}, "expected 6 followers"),
        ({"followers_model": "point-mass"}, "followers_model: expected quadrotor when flown"),
    ],
)
def test_check_names_file_key_and_expectation(tmp_path: Path, edits: dict, expected: str) -> None:
    cfg = formation_config(tmp_path, **edits)
    proc = subprocess.run(
        [sys.executable, "-m", "quadlink", "check", "--config", str(cfg)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"quadlink: error: {cfg}:") and expected in lines[0], lines


def test_urls_with_an_embedded_sim_and_without_one(tmp_path: Path) -> None:
    vehicles = [{"name": "leader", "role": "leader", "url": "udpin:127.0.0.1:14540"}] + [
        {"name": f"f{i}", "role": "follower", "url": f"udpin:127.0.0.1:{14541 + i}"} for i in range(6)
    ]
    with pytest.raises(QuadlinkError, match=r"vehicles\[0\].url: not used with sim: embedded"):
        check_flyable(load_scenario(formation_config(tmp_path, vehicles=vehicles)))
    s = load_scenario(
        formation_config(
            tmp_path, vehicles=[{k: v for k, v in x.items() if k != "url"} for x in vehicles], sim="none"
        )
    )
    with pytest.raises(QuadlinkError, match=r"vehicles\[0\].url: required"):
        check_flyable(s)
    bad = [dict(vehicles[0], url="udp:localhost"), *vehicles[1:]]
    with pytest.raises(QuadlinkError, match=r"vehicles\[0\].url: expected HOST:PORT"):
        load_scenario(formation_config(tmp_path, vehicles=bad, sim="none"))


def test_formation_geometry_checks(tmp_path: Path) -> None:
    s = load_scenario(formation_config(tmp_path, limits={"min_separation_m": 7.0}))
    sep = next(c for c in formation_checks(s) if c.name == "formation: separation")
    assert not sep.ok and "6.00 m" in sep.detail


def test_batched_followers_equal_one_by_one() -> None:
    from quadlink.control.gains import PAPER
    from quadlink.control.leader import Limits
    from quadlink.fly.control import FollowerTick, OuterLoop, followers_step

    rng = np.random.default_rng(3)

    def loops() -> list[OuterLoop]:
        return [OuterLoop("follower", PAPER, Limits(0.78, 0.6, 12.0 + i), 6.4) for i in range(3)]

    a, b = loops(), loops()
    for step in range(5):
        ticks = []
        for i in range(3):
            t = 0.02 * step + 0.004 * i  # each vehicle on its own clock
            st = Kinematics(t, rng.normal(size=3), rng.normal(size=3), 0.1, 0.0, np.zeros(3))
            ld = Kinematics(t, rng.normal(size=3), rng.normal(size=3), 0.3, 0.05, np.zeros(3))
            ticks.append((t, st, ld, rng.normal(size=3), rng.normal(size=3), 0.2))
        one = [loop.follower_step(*tk) for loop, tk in zip(a, ticks, strict=True)]
        many = followers_step([FollowerTick(loop, *tk) for loop, tk in zip(b, ticks, strict=True)])
        for x, y in zip(one, many, strict=True):
            assert np.allclose(x.eta_d, y.eta_d) and np.isclose(x.thrust_n, y.thrust_n) and x.flags == y.flags
            assert np.allclose(x.integral, y.integral)


def test_a_link_survives_garbage_and_counts_it(tmp_path: Path) -> None:
    """Real UDP on loopback: noise, a truncated packet, a bad CRC, an unknown id and a signed
    packet arrive among good ones; recv() returns the good ones, counts the rest, never raises,
    and the tlog holds exactly what was returned."""
    import socket

    from quadlink.mavlink.link import Link

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    tlog = TlogWriter(tmp_path / "g.tlog")
    link = Link(f"udpin:127.0.0.1:{port}", tlog)
    enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    good = bytes(mav.MAVLink_local_position_ned_message(5, 1, 2, -3, 0, 0, 0).pack(enc))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(good)
    unknown[7] = 0xEE  # message id 0xEE0000 + ...: no such message
    signer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key = bytes(32)
    signer.signing.sign_outgoing = True
    signed = bytes(mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(signer))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for data in (
            b"\x00" * 40,
            good[:9],
            bytes(bad_crc),
            good,
            bytes(unknown),
            good + good,
            signed,
            b"\xfd",
        ):
            tx.sendto(data, ("127.0.0.1", port))
        # loopback datagrams are queued by sendto itself; the loop only bounds a stuck read
        msgs = []
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and sum(m.get_type() == "LOCAL_POSITION_NED" for m in msgs) < 3:
            msgs += link.recv()
            time.sleep(0.01)
    finally:
        tx.close()
        link.close()
        tlog.close()
    kinds = [m.get_type() for m in msgs]
    assert kinds.count("LOCAL_POSITION_NED") == 3 and set(kinds) <= {"LOCAL_POSITION_NED", "HEARTBEAT"}
    assert link.bad >= 3 and link.received == len(msgs)
    log = mavutil.mavlink_connection(str(tmp_path / "g.tlog"), dialect="ardupilotmega")
    logged = []
    while (m := log.recv_match()) is not None:
        logged.append(m.get_type())
    assert logged == kinds
