"""Malformed input never stops a vehicle; lockstep runs are reproducible to the bit; the
command line starts, prints its endpoints and stops cleanly."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav
from sitl_client import Client, quat_ned

from sitl_mock.config import FleetConfig
from sitl_mock.fleet import Fleet
from sitl_mock.harness import free_base_port, running_fleet

ROOT = Path(__file__).resolve().parents[1]


def _valid_packets(rng: np.random.Generator, n: int) -> list[bytes]:
    enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    makers = [
        lambda: enc.command_long_encode(1, 1, int(rng.integers(0, 600)), 0, *rng.normal(0, 1e3, 7)),
        lambda: enc.set_attitude_target_encode(
            0,
            1,
            1,
            int(rng.integers(0, 256)),
            list(rng.normal(0, 2, 4)),
            *rng.normal(0, 50, 3),
            float(rng.normal(0.5, 2)),
        ),
        lambda: enc.param_set_encode(1, 1, b"COM_OF_LOSS_T", float(rng.normal(0, 1e6)), 9),
        lambda: enc.set_mode_encode(1, int(rng.integers(0, 256)), int(rng.integers(0, 2**32))),
        lambda: enc.set_position_target_local_ned_encode(
            0, 1, 1, int(rng.integers(0, 30)), 0, *rng.normal(0, 1e4, 11)
        ),
        lambda: enc.set_actuator_control_target_encode(
            0, int(rng.integers(0, 3)), 1, 1, list(rng.normal(0, 3, 8))
        ),
        lambda: enc.timesync_encode(int(rng.integers(0, 2**62)), int(rng.integers(0, 2**62))),
    ]
    return [bytes(makers[int(rng.integers(len(makers)))]().pack(enc)) for _ in range(n)]


def _mutate(rng: np.random.Generator, p: bytes) -> bytes:
    b = bytearray(p)
    kind = int(rng.integers(5))
    if kind == 0 and b:  # flip bits
        for _ in range(int(rng.integers(1, 4))):
            b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
    elif kind == 1:  # truncate
        b = b[: int(rng.integers(len(b)))]
    elif kind == 2:  # random bytes
        b = bytearray(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
    elif kind == 3 and len(b) > 5:  # unknown message id
        b[7:10] = bytes(rng.integers(0, 256, 3, dtype=np.uint8).tobytes())
    return bytes(b)


def test_fuzz_100k_packets_then_it_still_flies() -> None:
    rng = np.random.default_rng(11)
    base = free_base_port(1)
    fleet = Fleet(FleetConfig(n=1, base_port=base, speedup=4.0, ready_after_s=0.0), log=lambda _s: None)
    stop = threading.Event()
    try:
        v = fleet.links[0]
        valid = _valid_packets(rng, 20000)
        sent = 0
        while sent < 100_000:
            for _ in range(1000):
                p = valid[int(rng.integers(len(valid)))]
                v.down.push(fleet.t, p if rng.random() < 0.3 else _mutate(rng, p))
                sent += 1
            fleet.tick()
        c = v.counters
        assert c.bad_data > 10_000 and c.received > 10_000 and c.nonsense > 100
        assert np.all(np.isfinite(fleet.state.x))
        # The same vehicle, now running on its sockets, still flies for a clean client.
        thread = threading.Thread(target=fleet.run, args=(stop.is_set,), daemon=True)
        thread.start()
        cl = Client(f"udpin:127.0.0.1:{base}")
        cl.wait("HEARTBEAT")
        fleet.autopilots[0].armed = False  # whatever the fuzz left it in
        fleet.autopilots[0].mode = "AUTO.LOITER"
        assert cl.arm() == 0
        cl.stream(quat_ned(0, 0, 0), 0.6, 0.5)
        assert cl.px4_mode(6) == 0
        cl.stream(quat_ned(0, 0, 0), 0.6, 0.5)
        assert cl.latest["LOCAL_POSITION_NED"].vz < -0.5
        cl.close()
    finally:
        stop.set()
        if "thread" in locals():
            thread.join(timeout=10)
        fleet.close()


def test_fuzzed_vehicle_keeps_answering_over_udp() -> None:
    rng = np.random.default_rng(12)
    base = free_base_port(1)
    with running_fleet(FleetConfig(n=1, base_port=base, speedup=2.0, ready_after_s=0.0)) as fleet:
        c = Client(f"udpin:127.0.0.1:{base}")
        c.wait("HEARTBEAT")
        port = fleet.links[0].links[0].local[1]
        for p in _valid_packets(rng, 3000):
            c.conn.port.sendto(_mutate(rng, p), ("127.0.0.1", port))
        # asked again as a ground station would: 3000 datagrams at once may overflow the
        # socket's buffer on a loaded machine, and a dropped command is the kernel's, not ours
        assert _command_answered(c, 512, 148) == 0
        assert fleet.links[0].counters.bad_data > 100
        c.close()


def _lockstep_flight() -> np.ndarray:
    """A minimal client answering each telemetry stamp in lockstep; returns the trajectory."""
    base = free_base_port(1)
    # Until a client answers, a lockstep fleet runs paced (here at 0.2x, so the client is in
    # before anything happens); from the first answer on it waits for every answer.
    cfg = FleetConfig(
        n=1,
        base_port=base,
        speedup=0.2,
        lockstep=True,
        lockstep_hz=50.0,
        noise_pos_m=0.01,
        seed=3,
        ready_after_s=0.0,
    )
    traj = []
    with running_fleet(cfg):
        c = Client(f"udpin:127.0.0.1:{base}")
        c.wait("LOCAL_POSITION_NED", timeout=5)
        t_end = 6000
        while True:
            m = c.conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=2.0)
            assert m is not None, "lockstep stalled"
            if m.time_boot_ms > t_end:
                break
            traj.append((m.time_boot_ms, m.x, m.y, m.z, m.vz))
            # Commands go before the answer: whatever arrives before it is applied at this
            # boundary, at a fixed simulated time in every run.
            if m.time_boot_ms == 200:
                c.conn.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            if m.time_boot_ms == 1600:  # the stream has run for more than a second
                c.conn.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
            # A position-hold law on the reported state.
            altitude_error, climb_rate = 2.0 + m.z, -m.vz  # hold 2 m up (NED z is down)
            thrust = float(np.clip(0.5 + 0.1 * altitude_error - 0.2 * climb_rate, 0.0, 1.0))
            q = quat_ned(0.05 * np.sin(m.time_boot_ms / 500.0), 0.0, 0.0)
            c.attitude(q, thrust, echo_ms=m.time_boot_ms)
        c.close()
    return np.array(traj)


def test_lockstep_is_reproducible_to_the_bit() -> None:
    first = _lockstep_flight()
    load = subprocess.Popen([sys.executable, "-c", "while True: pass"])  # the other core, busy
    try:
        second = _lockstep_flight()
    finally:
        load.kill()
        load.wait()
    # Contact is made at a wall-clock moment; from the first stamp both runs saw, every
    # reported state is the same to the last bit.
    common = np.intersect1d(first[:, 0], second[:, 0])
    assert common.size > 250 and common[0] < 200
    a = first[np.isin(first[:, 0], common)]
    b = second[np.isin(second[:, 0], common)]
    assert np.array_equal(a, b)
    assert a[-1, 3] == pytest.approx(-2.0, abs=0.3)  # it flew, and held 2 m


def test_command_line_prints_endpoints_and_stops_on_sigterm(tmp_path: Path) -> None:
    base = free_base_port(3)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen(
        [sys.executable, "-m", "sitl_mock", "--vehicles", "3", "--base-port", str(base)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        lines = [p.stdout.readline() for _ in range(4)]  # type: ignore[union-attr]
        assert "3 px4 vehicle(s)" in lines[0]
        for i in range(3):
            assert (
                f"vehicle {i} (sysid {i + 1}): udp 127.0.0.1:{base + 40 + i} -> 127.0.0.1:{base + i}"
                in lines[i + 1]
            )
        c = Client(f"udpin:127.0.0.1:{base + 2}", sysid=3)
        assert c.wait("HEARTBEAT").autopilot == 12
        c.close()
        time.sleep(0.2)
        p.send_signal(signal.SIGTERM)
        out, _ = p.communicate(timeout=20)
        assert p.returncode == 0
        assert "stopped at t =" in out
    finally:
        if p.poll() is None:
            p.kill()


def test_command_line_errors_are_one_line() -> None:
    for args, expected in (
        (["--faults", "loss=3"], "--faults: loss=3"),
        (["--signing-key", "zz"], "--signing-key"),
        (["--vehicles", "0"], "--vehicles"),
    ):
        p = subprocess.run(
            [sys.executable, "-m", "sitl_mock", *args], cwd=ROOT, capture_output=True, text=True, timeout=60
        )
        assert p.returncode == 2
        assert p.stderr.count("\n") == 1 and expected in p.stderr and "Traceback" not in p.stderr


def test_a_runaway_vehicle_does_not_stop_the_fleet() -> None:
    """Full throttle for a minute: speeds overflow GLOBAL_POSITION_INT's cm/s fields unless
    they are clamped; the fleet keeps ticking and the other vehicle keeps reporting."""
    from sitl_mock.autopilot import Setpoint

    fleet = Fleet(FleetConfig(n=2, base_port=free_base_port(2), ready_after_s=0.0), log=lambda _s: None)
    try:
        ap = fleet.autopilots[0]
        ap.arm(True, True)
        for k in range(250 * 60):
            if k % 10 == 0:
                ap.on_setpoint(Setpoint("attitude", fleet.t, eta_enu_flu=(0.0, 0.0, np.pi / 2), thrust=1.0))
            if k == 300:
                assert ap.set_mode("OFFBOARD", fleet.t, True) == 0
            fleet.tick()
        assert fleet.state.x[0, 5] > 327.67  # beyond what an int16 of cm/s holds
        assert fleet.t == pytest.approx(60.0)
    finally:
        fleet.close()


def test_more_than_forty_vehicles_do_not_cross_talk() -> None:
    cfg = FleetConfig(n=45, base_port=20000)
    listen = {cfg.endpoint_ports(i)[0] for i in range(45)}
    send = {cfg.endpoint_ports(i)[1] for i in range(45)}
    assert not listen & send
    assert FleetConfig(n=7, base_port=14540).endpoint_ports(3) == (14583, 14543)  # PX4 SITL's


def _command_answered(c: Client, cmd: int, *params: float, tries: int = 6) -> int:
    for _ in range(tries - 1):
        try:
            return c.command(cmd, *params, timeout=2.0)
        except TimeoutError:
            continue
    return c.command(cmd, *params, timeout=10.0)


def _px4_ports(cfg: FleetConfig) -> list[int]:
    """Every UDP port a PX4 fleet binds: each vehicle's offboard and ground-station links."""
    base = cfg.base_port or 14540
    return [p for i in range(cfg.n) for p in (cfg.endpoint_ports(i)[0], base + 4030 + i)]


def _all_free(ports: list[int]) -> bool:
    import socket

    for port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


def _refused_closing_its_own(cfg: FleetConfig, error: type[Exception]) -> None:
    """Fleet(cfg) raises error, having closed what it opened itself: a socket left to the
    garbage collector says so in a ResourceWarning."""
    import gc
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ResourceWarning)
        with pytest.raises(error):
            Fleet(cfg)
        gc.collect()
    unclosed = [w for w in caught if issubclass(w.category, ResourceWarning)]
    assert not unclosed, [str(w.message) for w in unclosed]


def test_a_fleet_refused_leaves_no_port_bound() -> None:
    """Rates that do not divide are refused before a port is bound, and a port taken by
    someone else releases every port the fleet had bound already, the failing vehicle's own
    first one included."""
    import socket

    base = free_base_port(3)
    bad = FleetConfig(n=3, base_port=base, lockstep_hz=60.0)
    _refused_closing_its_own(bad, ValueError)
    assert _all_free(_px4_ports(bad))
    cfg = FleetConfig(n=3, base_port=base)
    taken = base + 4030 + 2  # vehicle 2's ground-station link, bound after its offboard one
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as blocker:
        blocker.bind(("127.0.0.1", taken))
        _refused_closing_its_own(cfg, OSError)
        assert _all_free([p for p in _px4_ports(cfg) if p != taken])
