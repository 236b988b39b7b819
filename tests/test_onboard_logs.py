"""Onboard logs: a real sitl_mock process flies one PX4 and one ArduPilot vehicle with
``--onboard-log``; the real parsers (pyulog, pymavlink's DFReader and their command-line tools)
read the .ulg and .bin it writes, and ``read_ulog`` / ``read_dataflash`` give back what the same
vehicle's MAVLink telemetry said during the flight, at the same boot-clock stamps."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import DFReader
from pyulog import ULog
from sitl_client import Client, quat_ned

from quadlink.errors import QuadlinkError
from quadlink.logs.dataflash import read_dataflash
from quadlink.logs.flightlog import VehicleLog
from quadlink.logs.ulog import read_ulog
from quadlink.model import frames
from sitl_mock.onboardlog.px4 import PX4_TOPICS
from sitl_mock.onboardlog.ulog import ULogWriter

ROOT = Path(__file__).resolve().parents[1]
SPEEDUP = 4.0
ROLL_NED, YAW_NED = math.radians(8.0), math.radians(30.0)  # flown: a small roll, turned 30 deg
Q_FLOWN = quat_ned(ROLL_NED, 0.0, YAW_NED)
EULER_ENU = np.array([ROLL_NED, 0.0, math.radians(60.0)])  # the same attitude, ENU/FLU
THRUST = {"px4": 0.55, "ardupilot": 0.40}  # above hover (0.5, 0.36): it leaves the ground
RECORDED = ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT")
HOME = (47.397742, 8.545594, 488.0)  # sitl_mock's default home: vehicle 1 spawns there


@dataclass
class Flight:
    log: Path
    telemetry: dict[str, list[Any]]  # by message type, everything the client got while streaming
    output: str


def _start(personality: str, folder: Path) -> tuple[subprocess.Popen[str], int]:
    cmd = [sys.executable, "-m", "sitl_mock", "--personality", personality, "--base-port", "auto"]
    cmd += ["--speedup", str(SPEEDUP), "--onboard-log", str(folder), "--ready-after", "0"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    base = None
    for _ in range(20):
        line = p.stdout.readline()  # type: ignore[union-attr]
        if line.startswith("sitl-mock: base port"):
            base = int(line.split()[-1])
        if not line or "sitl-mock: ready" in line:
            break
    if base is None:
        p.kill()
        raise RuntimeError(f"sitl-mock ({personality}) did not start: {p.communicate()[0]}")
    return p, base


def _stream(c: Client, thrust: float, sim_s: float, telemetry: dict[str, list[Any]]) -> None:
    """Send the flown attitude at 50 Hz (wall) for sim_s of the vehicle's own time (a loaded
    machine slows the simulator, not what it must have done), keeping every telemetry message
    of RECORDED."""
    wall_end = time.monotonic() + 60.0
    first_ms: int | None = None
    due = 0.0
    while (now := time.monotonic()) < wall_end:
        if now >= due:
            c.attitude(Q_FLOWN, thrust)
            due = now + 0.02
        m = c.conn.recv_match(blocking=True, timeout=0.005)
        if m is None or m.get_srcSystem() != c.sysid or m.get_type() not in RECORDED:
            continue
        telemetry.setdefault(m.get_type(), []).append(m)
        first_ms = m.time_boot_ms if first_ms is None else first_ms
        if m.time_boot_ms - first_ms >= sim_s * 1000.0:
            return
    raise TimeoutError(f"the vehicle's clock did not run {sim_s:g} s within a minute")


def _fly_px4(base: int) -> dict[str, list[Any]]:
    c = Client(f"udpin:127.0.0.1:{base}")
    telemetry: dict[str, list[Any]] = {}
    try:
        c.wait("HEARTBEAT")
        assert c.arm() == 0
        _stream(c, THRUST["px4"], 1.6, telemetry)  # > 1 s of setpoints: OFFBOARD is allowed
        assert c.px4_mode(6) == 0  # OFFBOARD
        _stream(c, THRUST["px4"], 6.0, telemetry)
    finally:
        c.close()
    return telemetry


def _fly_ardupilot(base: int) -> dict[str, list[Any]]:
    c = Client(f"tcp:127.0.0.1:{base}")
    telemetry: dict[str, list[Any]] = {}
    try:
        c.wait("HEARTBEAT")
        assert c.ap_mode(4) == 0  # GUIDED
        assert c.param_set("GUID_OPTIONS", 8) == 8  # SET_ATTITUDE_TARGET thrust is throttle
        assert c.arm() == 0
        _stream(c, THRUST["ardupilot"], 6.0, telemetry)
    finally:
        c.close()
    return telemetry


def _stop(p: subprocess.Popen[str], how: int) -> str:
    p.send_signal(how)
    out, _ = p.communicate(timeout=20)
    assert p.returncode == 0, out
    assert "stopped at t =" in out
    return out


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Flight]]:
    folders = {k: tmp_path_factory.mktemp(f"onboard_{k}") for k in ("px4", "ardupilot")}
    procs: list[subprocess.Popen[str]] = []
    try:
        px4, px4_base = _start("px4", folders["px4"])
        procs.append(px4)
        ap, ap_base = _start("ardupilot", folders["ardupilot"])
        procs.append(ap)
        tel_px4, tel_ap = _fly_px4(px4_base), _fly_ardupilot(ap_base)
        yield {
            # Stopped the two ways an operator stops it: the logs must be whole either way.
            "px4": Flight(folders["px4"] / "vehicle1.ulg", tel_px4, _stop(px4, signal.SIGTERM)),
            "ardupilot": Flight(folders["ardupilot"] / "vehicle1.bin", tel_ap, _stop(ap, signal.SIGINT)),
        }
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()


# --- the real parsers ---------------------------------------------------------------------


def test_pyulog_and_ulog_info_read_the_ulog(flights: dict[str, Flight]) -> None:
    path = flights["px4"].log
    ulog = ULog(str(path))
    assert not ulog.file_corruption
    names = {d.name for d in ulog.data_list}
    assert set(PX4_TOPICS) <= names
    assert ulog.msg_info_dict["sys_name"] == "PX4"
    assert ulog.initial_parameters["MAV_SYS_ID"] == 1
    assert any("Armed" in m.message for m in ulog.logged_messages)
    ulog_info = "import sys; from pyulog.info import main; sys.argv[0] = 'ulog_info'; main()"
    info = subprocess.run(
        [sys.executable, "-c", ulog_info, str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert info.returncode == 0, info.stderr
    assert "vehicle_attitude (0" in info.stdout and "SW Version: v1.14.0" in info.stdout


def test_dfreader_and_mavlogdump_read_the_dataflash_log(flights: dict[str, Flight]) -> None:
    path = flights["ardupilot"].log
    reader = DFReader.DFReader_binary(str(path))
    att = reader.recv_match(type="ATT")
    assert att is not None and att.TimeUS > 0
    assert reader.param("SYSID_THISMAV") == 1
    assert reader.mav_type == 2  # MAV_TYPE_QUADROTOR, from the "ArduCopter" MSG
    modes = [mode for mode, _t0, _t1 in reader.flightmode_list()]
    assert modes == ["UNKNOWN", "STABILIZE", "GUIDED"]  # UNKNOWN: the parameters, before any MODE
    dump = subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", "MODE,XKF1", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert dump.returncode == 0, dump.stderr
    assert "XKF1 {TimeUS :" in dump.stdout and "ModeNum : 4" in dump.stdout


# --- the readers against the telemetry ----------------------------------------------------


def _rows_at(stamps_ms: np.ndarray, wanted_ms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(index into wanted, index into stamps) of the stamps both have."""
    _, i_wanted, i_log = np.intersect1d(wanted_ms, stamps_ms, return_indices=True)
    return i_wanted, i_log


def _angle_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs((a - b + math.pi) % (2.0 * math.pi) - math.pi)


def _check_against_telemetry(v: VehicleLog, telemetry: dict[str, list[Any]], att_tol: float) -> None:
    pos = telemetry["LOCAL_POSITION_NED"]
    stamps = np.array([m.time_boot_ms for m in pos], dtype=np.float64)
    i_tel, i_log = _rows_at(v.kinematic.stamp_ms, stamps)
    assert i_tel.size > 0.9 * len(pos) and i_tel.size > 50  # nearly every report has its record
    ned = np.array([[m.x, m.y, m.z] for m in pos])[i_tel]
    ned_v = np.array([[m.vx, m.vy, m.vz] for m in pos])[i_tel]
    # float32 on both sides, from the same float64: the same numbers
    np.testing.assert_allclose(v.kinematic.pos_local_enu[i_log], frames.ned_to_enu(ned), rtol=0, atol=1e-6)
    np.testing.assert_allclose(v.kinematic.vel_enu[i_log], frames.ned_to_enu(ned_v), rtol=0, atol=1e-6)
    np.testing.assert_allclose(v.kinematic.t_s[i_log] * 1000.0, stamps[i_tel], atol=1e-6)
    assert float(np.ptp(v.kinematic.pos_local_enu[i_log, 2])) > 1.0  # it flew

    att = telemetry["ATTITUDE_QUATERNION"]
    stamps = np.array([m.time_boot_ms for m in att], dtype=np.float64)
    i_tel, i_log = _rows_at(v.attitude.stamp_ms, stamps)
    assert i_tel.size > 0.9 * len(att)
    q = np.array([[m.q1, m.q2, m.q3, m.q4] for m in att])[i_tel]
    told = frames.eulers_enu_flu_of_q_ned_frd(q)
    assert _angle_error(v.attitude.euler_enu_flu[i_log], told).max() < att_tol
    rates = frames.body_rates_frd_to_flu(np.array([[m.rollspeed, m.pitchspeed, m.yawspeed] for m in att]))
    np.testing.assert_allclose(v.attitude.rates_flu[i_log], rates[i_tel], rtol=0, atol=1e-5)
    # The attitude it was in when the stream ended is the one flown: rolled right 8 deg, the
    # nose 60 deg from east (the stream stopped later, so the log goes on after it).
    assert _angle_error(v.attitude.euler_enu_flu[i_log[-1]], EULER_ENU).max() < math.radians(1.0)

    glob = telemetry["GLOBAL_POSITION_INT"]
    stamps = np.array([m.time_boot_ms for m in glob], dtype=np.float64)
    i_tel, i_log = _rows_at(np.round(v.global_position.t_s * 1000.0), stamps)
    assert i_tel.size > 0.9 * len(glob)
    lat = np.array([m.lat * 1e-7 for m in glob])[i_tel]
    np.testing.assert_allclose(v.global_position.lat_deg[i_log], lat, rtol=0, atol=2e-7)


def _check_setpoints_followed(
    v: VehicleLog, telemetry: dict[str, list[Any]], thrust: float, att_tol: float
) -> None:
    """In the last simulated second of the stream (the client's last report), the setpoint
    the vehicle followed is the one it was sent."""
    end_s = telemetry["ATTITUDE_QUATERNION"][-1].time_boot_ms / 1000.0
    last = (v.target.t_s > end_s - 1.0) & (v.target.t_s <= end_s)
    assert last.sum() > 40
    assert _angle_error(v.target.euler_enu_flu[last], EULER_ENU).max() < att_tol + 1e-6
    np.testing.assert_allclose(v.target.thrust[last], thrust, atol=1e-6)


def test_read_ulog_agrees_with_the_vehicles_telemetry(flights: dict[str, Flight]) -> None:
    f = flights["px4"]
    log = read_ulog(f.log)
    assert log.format == "ulog" and log.problems == [] and set(log.vehicles) == {1}
    v = log.vehicles[1]
    assert (v.source, v.autopilot, v.sysid) == ("ulog", "px4", 1)
    _check_against_telemetry(v, f.telemetry, att_tol=1e-6)
    _check_setpoints_followed(v, f.telemetry, THRUST["px4"], att_tol=1e-6)
    names = [mode for _t, mode in v.modes]
    assert names[0] == "AUTO.LOITER" and "OFFBOARD" in names
    assert [armed for _t, armed in v.armed][:2] == [False, True]
    assert v.home == pytest.approx(HOME)
    assert any(t.text == "Armed" and t.severity == 6 for t in v.texts)
    assert v.counts["vehicle_attitude"] == v.attitude.t_s.size > 100


def test_read_dataflash_agrees_with_the_vehicles_telemetry(flights: dict[str, Flight]) -> None:
    f = flights["ardupilot"]
    log = read_dataflash(f.log)
    assert log.format == "dataflash" and log.problems == [] and set(log.vehicles) == {1}
    v = log.vehicles[1]
    assert (v.source, v.autopilot, v.sysid) == ("dataflash", "ardupilot", 1)
    centidegree = math.radians(0.01)  # ATT and XKF1 store angles in centidegrees
    _check_against_telemetry(v, f.telemetry, att_tol=0.5 * centidegree + 1e-6)
    _check_setpoints_followed(v, f.telemetry, THRUST["ardupilot"], att_tol=0.5 * centidegree)
    assert [mode for _t, mode in v.modes] == ["STABILIZE", "GUIDED"]
    assert [armed for _t, armed in v.armed] == [True]
    assert v.home == pytest.approx(HOME)
    assert any(t.text == "Armed" for t in v.texts)


# --- broken files -------------------------------------------------------------------------


@pytest.mark.parametrize(("kind", "read"), [("px4", read_ulog), ("ardupilot", read_dataflash)])
def test_a_truncated_log_is_read_up_to_the_cut(
    flights: dict[str, Flight], tmp_path: Path, kind: str, read: Any
) -> None:
    whole = read(flights[kind].log).vehicles[1]
    data = flights[kind].log.read_bytes()
    cut = tmp_path / f"cut{flights[kind].log.suffix}"
    cut.write_bytes(data[: _inside_a_record(data, len(data) * 3 // 5, kind)])
    log = read(cut)
    assert len(log.problems) == 1 and "truncated" in log.problems[0] and str(cut) in log.problems[0]
    part = log.vehicles[1]
    n = part.kinematic.t_s.size
    assert 0.4 * whole.kinematic.t_s.size < n < 0.8 * whole.kinematic.t_s.size
    np.testing.assert_array_equal(part.kinematic.pos_local_enu, whole.kinematic.pos_local_enu[:n])
    read_up_to = float(log.problems[0].split("read up to t = ")[1].split()[0])
    assert part.kinematic.t_s[-1] - 1e-3 <= read_up_to < part.kinematic.t_s[-1] + 0.021  # one record on


def _inside_a_record(data: bytes, near: int, kind: str) -> int:
    """A length that ends inside the first record starting at or after byte ``near`` (a fixed
    offset may fall on a boundary: the log's content follows the flight's timing)."""
    if kind == "px4":  # ULog: a 16-byte header, then records of (uint16 size, uint8 type, payload)
        i = 16
        while i < near:
            i += 3 + int.from_bytes(data[i : i + 2], "little")
        assert int.from_bytes(data[i : i + 2], "little") >= 2
        return i + 3 + 1
    i = data.index(b"\xa3\x95", near)  # dataflash: each record starts with 0xA3 0x95, type
    return i + 4


@pytest.mark.parametrize(
    ("read", "what"), [(read_ulog, "not a PX4 ULog"), (read_dataflash, "not an ArduPilot dataflash log")]
)
def test_what_is_not_a_log_is_a_one_line_error(
    flights: dict[str, Flight], tmp_path: Path, read: Any, what: str
) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("a flight log this is not\n" * 50)
    other = flights["ardupilot" if read is read_ulog else "px4"].log  # the other format
    for path in (text, other, tmp_path / "missing.ulg", tmp_path / "empty"):
        if path.name == "empty":
            path.write_bytes(b"")
        with pytest.raises(QuadlinkError) as exc:
            read(path)
        message = str(exc.value)
        assert message.startswith(f"{path}: {what}: ") and "\n" not in message


# --- the quaternion's convention, without the simulator --------------------------------------


def test_ulog_q_rotates_the_frd_body_into_ned(tmp_path: Path) -> None:
    """PX4's vehicle_attitude.q rotates FRD body vectors into NED. A q built from a rotation
    matrix (not from Euler angles) reads back as the ENU/FLU attitude that points the nose,
    the right wing and the belly where R(q) points them."""
    roll, pitch, yaw = 0.5, -0.3, 2.2  # NED/FRD
    cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (math.cos, math.sin))
    r_ned_frd = np.array(
        [
            [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
            [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
            [-sp, sr * cp, cr * cp],
        ]
    )
    w = math.sqrt(1.0 + np.trace(r_ned_frd)) / 2.0
    q = (w, *((r_ned_frd[k, j] - r_ned_frd[j, k]) / (4.0 * w) for j, k in ((1, 2), (2, 0), (0, 1))))
    path = tmp_path / "q.ulg"
    topics = {"vehicle_attitude": PX4_TOPICS["vehicle_attitude"]}
    writer = ULogWriter(path, 0, topics, {"sys_name": "PX4"}, {"MAV_SYS_ID": 7})
    writer.data("vehicle_attitude", 10_000, 10_000, *q, 0.0, 0.0, 0.0, 0.0, 0)
    writer.file.close()
    v = read_ulog(path).vehicles[7]
    r_enu, p_enu, y_enu = v.attitude.euler_enu_flu[0]
    c = np.cos
    s = np.sin
    r_enu_flu = np.array(
        [
            [c(p_enu) * c(y_enu), s(r_enu) * s(p_enu) * c(y_enu) - c(r_enu) * s(y_enu), 0.0],
            [c(p_enu) * s(y_enu), s(r_enu) * s(p_enu) * s(y_enu) + c(r_enu) * c(y_enu), 0.0],
            [-s(p_enu), s(r_enu) * c(p_enu), 0.0],
        ]
    )
    ned_of_enu = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    nose, right_wing = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])  # FRD
    # FLU: the nose is +x, the right wing is -y
    np.testing.assert_allclose(ned_of_enu @ r_enu_flu[:, 0], r_ned_frd @ nose, atol=1e-6)
    np.testing.assert_allclose(ned_of_enu @ -r_enu_flu[:, 1], r_ned_frd @ right_wing, atol=1e-6)
    assert v.attitude.stamp_ms[0] == 10.0  # timestamp // 1000, PX4's time_boot_ms


def test_the_onboard_log_folder_must_be_writable(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    p = subprocess.run(
        [sys.executable, "-m", "sitl_mock", "--base-port", "auto", "--onboard-log", str(blocker / "logs")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "--onboard-log" in p.stderr and "Traceback" not in p.stderr


def test_a_scenario_names_the_folder_and_the_flag_overrides_it(tmp_path: Path) -> None:
    from sitl_mock.cli import build_parser, config_from_args

    scenario = tmp_path / "scenario.yaml"
    scenario.write_text("fleet: 2\nonboard_log: logs\n")
    cfg = config_from_args(build_parser().parse_args(["--scenario", str(scenario)]))
    assert cfg.onboard_log == str(tmp_path / "logs")  # next to the scenario, not the cwd
    args = ["--scenario", str(scenario), "--onboard-log", str(tmp_path / "elsewhere")]
    assert config_from_args(build_parser().parse_args(args)).onboard_log == str(tmp_path / "elsewhere")
