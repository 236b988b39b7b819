"""``quadlink replay`` on real logs: a formation flown with ``quadlink fly`` against sitl_mock
(lossy, delayed links, so that the prediction, the schedule and the bias observer all act),
replayed into the same metrics; the what-if giving back the flown setpoints; playback onto a
real UDP socket; logs quadlink did not write; and damaged logs."""

from __future__ import annotations

import json
import math
import socket
import struct
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil

from quadlink import cli
from tests.flyhelp import fly, formation_config

DURATION_S = 14.0  # the mission holds the take-off transient and the 10 s gust


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One faulty-link formation flight, shared by the tests that read its log."""
    tmp = tmp_path_factory.mktemp("flown")
    cfg = formation_config(tmp, sim={"faults": "loss=0.1,delay=0.02,jitter=0.01"}, gains="real-link")
    code, doc = fly(cfg, tmp / "run", DURATION_S)
    assert doc, "the flight wrote no metrics"
    return {"config": cfg, "tlog": tmp / "run" / "flight.tlog", "metrics": doc, "code": code, "tmp": tmp}


def test_the_lossy_flight_holds_the_formation(flown: dict[str, Any]) -> None:
    """10 % loss and 20 +- 10 ms one way on every link, both directions, lockstep, with the
    gain profile for real links (the paper's ISMC gains peak at 0.26-0.56 m here): the flight
    whose log the tests below read is itself OK."""
    doc = flown["metrics"]
    assert doc["completed"] and not doc["diverged"] and doc["vehicles_lost"] == []
    assert flown["code"] == 0 and doc["verdict"] is None
    # 0.47-0.50 mm in four runs (local, loaded, CI): twice that
    assert doc["vehicles"]["leader"]["steady_mean_norm_m"] <= 1e-3
    # the 10 s gust, timed on the fleet's scenario clock (9.98 s of mission time in one CI run)
    peaks = {n: v["events"][0]["peak_norm_m"] for n, v in doc["vehicles"].items() if v["role"] == "follower"}
    assert len(peaks) == 6 and all(p <= 0.5 for p in peaks.values()), peaks
    assert all(d is not None and 25.0 < d < 90.0 for d in doc["loop_delay_ms"].values()), doc["loop_delay_ms"]


def _replay(*argv: str) -> tuple[int, dict[str, Any]]:
    out = Path(argv[argv.index("--out") + 1])
    code = cli.main(["replay", *argv])
    path = out / "metrics.json"
    return code, json.loads(path.read_text()) if path.exists() else {}


def _numbers(a: Any, b: Any, path: str = "") -> Iterator[tuple[str, float, float]]:
    """Every numeric leaf of a, beside b's at the same place (b must have the same shape)."""
    if isinstance(a, dict):
        assert set(a) <= set(b), (path, set(a) - set(b))
        for k in a:
            yield from _numbers(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            yield from _numbers(x, y, f"{path}[{i}]")
    elif isinstance(a, bool) or a is None or isinstance(a, str):
        assert a == b, (path, a, b)
    else:
        yield path, float(a), float(b)


def _assert_the_live_ones(live: Any, replayed: Any) -> list[tuple[str, float, float]]:
    """The replayed metrics are the live ones: to the README's 1e-12 m (twice that; 7e-15
    measured), the leader's attitude error (``att_*``) to the float32 rounding of its logged
    attitude setpoint (the README's 3e-8 rad at worst, twice that; 0.7-1.6e-12 rad measured)."""
    leaves = list(_numbers(live, replayed))
    for attitude, bound in ((False, 2e-12), (True, 6e-8)):
        group = [p for p in leaves if ("att_" in p[0]) == attitude]
        worst = max(group, key=lambda p: abs(p[1] - p[2]))
        assert abs(worst[1] - worst[2]) <= bound, worst
    return leaves


def test_replayed_metrics_equal_the_live_ones(flown: dict[str, Any], tmp_path: Path) -> None:
    code, doc = _replay(str(flown["tlog"]), "--config", str(flown["config"]), "--out", str(tmp_path / "r"))
    assert code == 0
    live = flown["metrics"]
    assert doc["events_s"] == live["events_s"] and doc["duration_s"] == pytest.approx(live["duration_s"])
    assert set(doc["vehicles"]) == set(live["vehicles"]) and len(live["vehicles"]) == 7
    leaves = _assert_the_live_ones(live["vehicles"], doc["vehicles"])
    assert len(leaves) > 120  # rms, steady, max, tilt, limits, events, attitude: per vehicle
    # beyond the shape: the link and the modes, on the flight's clock
    link = doc["link"]["leader"]
    # 50 Hz sent, 10 % lost each way: about 45 Hz of telemetry arrive, and up to as many
    # setpoints leave (a loop pass that finds two reports answers the newest only: on a loaded
    # machine the loop falls behind the jittered link now and then)
    assert 42.0 < link["telemetry"]["rate_hz"] < 48.0
    assert 33.0 < link["setpoints"]["rate_hz"] <= link["telemetry"]["rate_hz"] + 0.5
    # on the vehicle's clock: in OFFBOARD through the mission (and before it, while a lost
    # COMMAND_ACK of another vehicle was retried), then landing; a mode is seen in a 1 Hz
    # HEARTBEAT, up to 2 s late if one is lost (CI saw 13.0 s for a 14 s mission)
    modes = doc["modes_s"]["leader"]
    assert modes["OFFBOARD"] >= DURATION_S - 2.0 and modes["AUTO.LAND"] > 0.5, modes
    for name in ("index.html", "trajectory_3d.png", "errors.png", "attitude.png", "modes.png"):
        assert (tmp_path / "r" / name).stat().st_size > 1000, name
    html = (tmp_path / "r" / "index.html").read_text()
    assert "follower6" in html and "errors.png" in html


def test_without_the_config_the_logs_own_reference_is_used(flown: dict[str, Any], tmp_path: Path) -> None:
    code, doc = _replay(str(flown["tlog"]), "--out", str(tmp_path / "r"))
    assert code == 0
    live = flown["metrics"]["vehicles"]
    for name, v in doc["vehicles"].items():
        assert v["errors_from"].startswith("the log's own reference")
        # float32 positions of a few metres: micrometres (the README), 5e-8 m measured; the
        # followers' desired positions are the tick's prediction of the leader, which the
        # lockstep flight has exactly
        assert v["steady_mean_norm_m"] == pytest.approx(live[name]["steady_mean_norm_m"], abs=2e-6), name


def test_what_if_with_the_flown_gains_gives_back_the_flown_setpoints(
    flown: dict[str, Any], tmp_path: Path
) -> None:
    gains = tmp_path / "same.yaml"
    gains.write_text("gains: real-link\n")
    out = tmp_path / "r"
    code, doc = _replay(
        str(flown["tlog"]), "--config", str(flown["config"]), "--out", str(out), "--what-if", str(gains)
    )
    assert code == 0
    ticks = {name: v["samples"] for name, v in flown["metrics"]["vehicles"].items()}
    for name, v in doc["what_if"]["vehicles"].items():
        assert v["compared"] == v["ticks"] >= ticks[name] - 1, name  # every tick re-run
        # the float32 rounding of the logged setpoints: the README's 3e-8 rad at worst, twice that
        assert max(v["max_abs_rad"]) < 6e-8 and v["thrust_max_abs"] < 6e-8, (name, v)
    assert (out / "whatif.png").stat().st_size > 1000


def test_what_if_with_other_gains_changes_only_what_they_act_on(
    flown: dict[str, Any], tmp_path: Path
) -> None:
    gains = tmp_path / "soft.yaml"
    gains.write_text("gains:\n  profile: real-link\n  formation:\n    mu: [12, 12, 6]\n    k: [5, 3, 5]\n")
    code, doc = _replay(
        str(flown["tlog"]),
        "--config",
        str(flown["config"]),
        "--out",
        str(tmp_path / "r"),
        "--what-if",
        str(gains),
    )
    assert code == 0
    v = doc["what_if"]["vehicles"]
    # the ISMC gains do not touch the leader's RISE: its setpoints are the flown ones, to the
    # float32 rounding of the logged ones (the README's 3e-8 at worst)
    assert max(v["leader"]["max_abs_rad"]) < 6e-8 and v["leader"]["thrust_max_abs"] < 6e-8, v["leader"]
    for i in range(1, 7):
        assert max(v[f"follower{i}"]["max_abs_rad"]) > math.radians(0.1), v[f"follower{i}"]


def test_what_if_needs_the_config(
    flown: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    gains = tmp_path / "g.yaml"
    gains.write_text("gains: paper\n")
    code, _ = _replay(str(flown["tlog"]), "--out", str(tmp_path / "r"), "--what-if", str(gains))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err[-1].startswith("quadlink: error: --what-if") and "--config" in err[-1]


def test_playback_onto_a_link_as_a_user_runs_it(flown: dict[str, Any]) -> None:
    """``quadlink replay LOG --play udpout:...`` in a subprocess: a UDP socket receives the
    vehicles' packets byte for byte, and none of what quadlink itself sent or logged."""
    log = mavutil.mavlink_connection(str(flown["tlog"]), dialect="ardupilotmega")
    expected: Counter[bytes] = Counter()
    while (m := log.recv_match()) is not None:
        if m.get_srcSystem() in range(1, 8):
            expected[bytes(m.get_msgbuf())] += 1
    log.close()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)  # a burst must not overflow it
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    port = sock.getsockname()[1]
    argv = [sys.executable, "-m", "quadlink", "replay", str(flown["tlog"]), "--speed", "4"]
    proc = subprocess.Popen(
        [*argv, "--play", f"udpout:127.0.0.1:{port}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    got: Counter[bytes] = Counter()
    started = time.monotonic()
    try:
        while time.monotonic() - started < 120:
            try:
                got[sock.recv(65535)] += 1
            except TimeoutError:
                if proc.poll() is not None:
                    break
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
        sock.close()
    assert proc.returncode == 0, err[-2000:]
    assert "OK: played" in out
    assert {p[5] for p in got} == set(range(1, 8))  # MAVLink 2 header: sysid
    missing, extra = expected - got, got - expected
    assert not extra, list(extra)[:3]
    assert sum(missing.values()) <= 0.001 * sum(expected.values()), sum(missing.values())


# ---------------------------------------------------------------------- damaged logs
def _records(path: Path) -> list[bytes]:
    """The tlog's records as they are (8-byte stamp + packet), by walking its framing."""
    data = path.read_bytes()
    out, i = [], 0
    while i + 10 <= len(data):
        magic, n = data[i + 8], data[i + 9]
        size = 8 + (12 + n + (13 if data[i + 10] & 1 else 0) if magic == 0xFD else 8 + n)
        out.append(data[i : i + size])
        i += size
    return out


def test_a_damaged_log_is_read_as_far_as_it_goes(
    flown: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recs = _records(flown["tlog"])
    half = len(recs) // 2
    bad = bytearray(b"".join(recs[:half]))
    k = next(i for i in range(half // 3, half) if recs[i][8] == 0xFD and recs[i][9] > 4)
    bad[sum(map(len, recs[:k])) + 8 + 12] ^= 0xFF  # a flipped payload byte: one bad CRC
    bad += b"\x00garbage that is not MAVLink\xfd\x09"  # noise between records
    stamp = struct.unpack(">Q", recs[half][:8])[0]
    bad += struct.pack(">Q", stamp - 5_000_000) + recs[half][8:]  # the clock jumps back 5 s
    # sysid 3 vanishes for the second half of what is left
    rest = [r for r in recs[half + 1 :] if not (r[8] == 0xFD and r[13] == 3)]
    bad += b"".join(rest)
    bad += recs[-1][: len(recs[-1]) // 2]  # and the file ends mid-record
    path = tmp_path / "damaged.tlog"
    path.write_bytes(bytes(bad))
    code, doc = _replay(str(path), "--config", str(flown["config"]), "--out", str(tmp_path / "r"))
    assert code == 0
    problems = " | ".join(doc["log_problems"])
    for word in ("bad CRC", "garbage skipped", "the log was cut", "stamped earlier"):
        assert word in problems, (word, problems)
    assert doc["link"]["follower2"]["vanished_at_s"] is not None
    assert doc["link"]["follower1"]["vanished_at_s"] is None
    assert doc["vehicles"]["leader"]["samples"] > 0.9 * flown["metrics"]["vehicles"]["leader"]["samples"]
    assert "warning:" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("content", "words"),
    [(b"", "empty"), (b"name: formation\nduration_s: 10\n" * 50, "not a MAVLink telemetry log")],
)
def test_a_file_that_is_not_a_log_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes, words: str
) -> None:
    path = tmp_path / "not.tlog"
    path.write_bytes(content)
    code = cli.main(["replay", str(path), "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("quadlink: error: ") and words in err[0], err


def test_a_missing_log_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = cli.main(["replay", str(tmp_path / "nope.tlog"), "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "nope.tlog" in err[0]


# ---------------------------------------------------------------------- logs quadlink did not write
def test_a_log_pymavlink_wrote_while_a_plain_client_flew(tmp_path: Path) -> None:
    """pymavlink's own tlog writer (``setup_logfile``: it logs what a TCP link receives) on a
    plain script flying an ArduPilot-personality sitl_mock vehicle; replayed without a config."""
    from sitl_client import Client, quat_ned

    from quadlink.replay.load import read_logs
    from quadlink.replay.rebuild import rebuild
    from sitl_mock.config import FleetConfig
    from sitl_mock.harness import free_base_port, running_fleet

    path = tmp_path / "script.tlog"
    base = free_base_port(1, "ardupilot")
    with running_fleet(
        FleetConfig(
            n=1, personality="ardupilot", base_port=base, speedup=4.0, ready_after_s=0.0, attitude="companion"
        )
    ):
        c = Client(f"tcp:127.0.0.1:{base}")
        try:
            c.conn.setup_logfile(str(path))
            c.wait("HEARTBEAT")
            assert c.ap_mode(4) == 0 and c.param_set("GUID_OPTIONS", 8) == 8 and c.arm() == 0
            c.stream(quat_ned(0.0, 0.0, 0.0), 0.42, 0.6)  # climb
            c.stream(quat_ned(0.05, 0.0, 0.3), 0.36, 0.4)  # a little roll, turned
            last = c.latest["LOCAL_POSITION_NED"]
            assert c.ap_mode(9) == 0
            c.wait("STATUSTEXT", lambda m: "disarmed" in m.text, timeout=30)
            c.pump(0.3)
        finally:
            c.conn.logfile.close()
            c.close()
    code, doc = _replay(str(path), "--out", str(tmp_path / "r"))
    assert code == 0
    v = doc["vehicles"]["sysid1"]
    assert v["role"] == "vehicle" and "steady_mean_norm_m" not in v  # no reference without a config
    link = doc["link"]["sysid1"]
    assert link["autopilot"] == "ardupilot" and link["telemetry"]["rate_hz"] > 20.0 and link["gaps"] == []
    modes = doc["modes_s"]["sysid1"]
    assert modes["GUIDED"] > 0.5 and modes["LAND"] > 0.5 and modes["(armed)"] > 2.0, modes
    for name in ("trajectory_3d.png", "position.png", "attitude.png", "modes.png", "index.html"):
        assert (tmp_path / "r" / name).exists(), name
    # frames: the replayed track is the client's NED telemetry turned into ENU
    f = rebuild(read_logs([path]), None)
    kin = f.members[0].log.kinematic
    k = int(np.nonzero(kin.stamp_ms == last.time_boot_ms)[0][0])
    assert kin.pos_local_enu[k] == pytest.approx([last.y, last.x, -last.z], abs=1e-6)
    assert max(p[2] for p in f.members[0].track.pos) > 0.3  # it climbed: z is up


@pytest.mark.parametrize(("personality", "suffix"), [("px4", "ulg"), ("ardupilot", "bin")])
def test_the_vehicles_own_logs_give_the_formation_metrics(
    tmp_path: Path, personality: str, suffix: str
) -> None:
    """The fleet's onboard logs (PX4 ULog, ArduPilot dataflash: one vehicle each, read
    together) measured against the config: close to what the flight measured live. Not equal:
    they hold every 50 Hz state, not just the ticks, and their mission clock is fitted."""
    # the PX4 flight also logs no controller signals: its tlog is replayed from its setpoints
    logging = {"signals": personality != "px4"}
    cfg = formation_config(tmp_path, sim={"personality": personality, "onboard_log": True}, logging=logging)
    code, live = fly(cfg, tmp_path / "run", DURATION_S)
    assert code == 0
    if personality == "px4":
        code, doc = _replay(
            str(tmp_path / "run" / "flight.tlog"), "--config", str(cfg), "--out", str(tmp_path / "t")
        )
        assert code == 0
        for name, v in live["vehicles"].items():
            for key in ("rms_m", "steady_mean_abs_m", "max_abs_m"):  # the README: to 1e-12 m
                assert doc["vehicles"][name][key] == pytest.approx(v[key], abs=2e-12), (name, key)
    logs = sorted((tmp_path / "run" / "onboard").glob(f"vehicle*.{suffix}"))
    assert len(logs) == 7
    code, doc = _replay(*map(str, logs), "--config", str(cfg), "--out", str(tmp_path / "r"))
    assert code == 0
    assert doc["log_format"] == ("ulog" if suffix == "ulg" else "dataflash")
    lead, lead_live = doc["vehicles"]["leader"], live["vehicles"]["leader"]
    assert lead["steady_mean_norm_m"] < 5e-3 and lead_live["steady_mean_norm_m"] < 5e-3
    # the README: the live metrics to 0.01 mm (leader) and 0.5 mm (follower peaks); twice that
    # (measured: leader 0.011 mm (ULog), 0.014 mm (dataflash); peaks 0.3-0.9 mm, 0.3-0.7 mm)
    steady = abs(lead["steady_mean_norm_m"] - lead_live["steady_mean_norm_m"])
    assert steady <= 2e-5, (lead["steady_mean_norm_m"], lead_live["steady_mean_norm_m"])
    for i in range(1, 7):
        v, w = doc["vehicles"][f"follower{i}"], live["vehicles"][f"follower{i}"]
        peak, peak_live = v["events"][0]["peak_norm_m"], w["events"][0]["peak_norm_m"]
        assert peak == pytest.approx(peak_live, rel=0.0, abs=1e-3), (i, peak, peak_live)
    following = "OFFBOARD" if personality == "px4" else "GUIDED"
    assert doc["modes_s"]["leader"][following] >= DURATION_S - 0.5
    assert "taken as one clock" in " ".join(doc["log_problems"])
    # the what-if runs on them too, against the setpoints each vehicle reports following
    gains = tmp_path / "g.yaml"
    gains.write_text("gains: paper\n")
    code, doc = _replay(
        *map(str, logs), "--config", str(cfg), "--out", str(tmp_path / "w"), "--what-if", str(gains)
    )
    assert code == 0
    assert all(v["compared"] > 0.9 * v["ticks"] > 500 for v in doc["what_if"]["vehicles"].values())


def _strip_ours(recs: list[bytes]) -> list[bytes]:
    """What a ground station beside the flight would have logged: the traffic, without
    quadlink's log-only records (STATUSTEXT 253 and DEBUG_FLOAT_ARRAY 350 from 255/191)."""
    return [
        r
        for r in recs
        if not (
            r[8] == 0xFD
            and r[13] == 255
            and r[14] == 191
            and int.from_bytes(r[15:18], "little") in (253, 350)
        )
    ]


def test_someone_elses_log_of_the_flight_with_its_config(flown: dict[str, Any], tmp_path: Path) -> None:
    """The same flight as a ground station logs it (no quadlink records), its clock set back
    3 s halfway: the vehicles are found by system id, their clocks related, the mission
    start fitted; the formation metrics come out near the live ones."""
    recs = _strip_ours(_records(flown["tlog"]))
    half = len(recs) // 2
    back = [struct.pack(">Q", struct.unpack(">Q", r[:8])[0] - 3_000_000) + r[8:] for r in recs[half:]]
    path = tmp_path / "gcs.tlog"
    path.write_bytes(b"".join(recs[:half] + back))
    code, doc = _replay(str(path), "--config", str(flown["config"]), "--out", str(tmp_path / "r"))
    assert code == 0
    assert "stamped earlier" in " ".join(doc["log_problems"])
    _near_the_live_ones(doc, flown["metrics"]["vehicles"])


def test_someone_elses_log_with_the_leader_silent_before_the_mission(
    flown: dict[str, Any], tmp_path: Path
) -> None:
    """A ground station's log in which the leader's reports were lost for most of the wait
    before the mission (CI's loaded run lost seconds of telemetry there): the followers' clocks
    are related to the leader's by reports logged together, not across the gap."""
    recs = _records(flown["tlog"])
    start = next(k for k, r in enumerate(recs) if r[8] == 0xFD and b"ql_ctl" in r)
    lo, hi = start // 10, start * 9 // 10
    leader = [k for k in range(lo, hi) if recs[k][8] == 0xFD and recs[k][13] == 1]
    dropped = set(leader)
    silent = _strip_ours([r for k, r in enumerate(recs) if k not in dropped])
    path = tmp_path / "gap.tlog"
    path.write_bytes(b"".join(silent))
    code, doc = _replay(str(path), "--config", str(flown["config"]), "--out", str(tmp_path / "r"))
    assert code == 0
    gap = doc["link"]["leader"]["gaps"]
    assert max(g["length_s"] for g in gap) > 5.0, gap  # the cut is there
    _near_the_live_ones(doc, flown["metrics"]["vehicles"])


def _near_the_live_ones(doc: dict[str, Any], live: dict[str, Any]) -> None:
    assert doc["vehicles"]["leader"]["steady_mean_norm_m"] < 0.01
    for i in range(1, 7):
        got, want = doc["vehicles"][f"follower{i}"], live[f"follower{i}"]
        assert got["events"][0]["peak_norm_m"] == pytest.approx(
            want["events"][0]["peak_norm_m"], rel=0.3, abs=0.01
        ), i
        assert got["steady_mean_norm_m"] < 3 * want["steady_mean_norm_m"] + 0.01, i


def test_a_lost_world_record_loses_that_vehicle_only(flown: dict[str, Any], tmp_path: Path) -> None:
    recs = _records(flown["tlog"])
    world = [
        k
        for k, r in enumerate(recs)
        if r[8] == 0xFD
        and int.from_bytes(r[15:18], "little") == 350
        and b"ql_world" in r
        and r[8 + 10 + 8] == 2
    ]
    assert len(world) == 1  # follower2's: array_id follows time_usec (data[] is an extension)
    path = tmp_path / "lost.tlog"
    path.write_bytes(b"".join(r for k, r in enumerate(recs) if k != world[0]))
    code, doc = _replay(str(path), "--config", str(flown["config"]), "--out", str(tmp_path / "r"))
    assert code == 0
    assert "follower2" not in doc["vehicles"] and any("follower2" in p for p in doc["log_problems"])
    live = {k: v for k, v in flown["metrics"]["vehicles"].items() if k != "follower2"}
    _assert_the_live_ones(live, doc["vehicles"])  # the other vehicles' metrics


def test_a_config_that_is_not_the_flights_is_refused(
    flown: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = formation_config(tmp_path, flight={"start": "takeoff"})  # the reference 2.5 m higher
    code, _ = _replay(str(flown["tlog"]), "--config", str(other), "--out", str(tmp_path / "r"))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and "reference: expected the config this flight was flown with" in err[-1]
    assert not (tmp_path / "r").exists()


def test_a_log_of_positions_only_and_rates_only_setpoints(tmp_path: Path) -> None:
    """A minimal log (heartbeats and positions, setpoints that ask for body rates only) still
    gives a track, modes and link figures; a rates-only setpoint is not drawn as an attitude."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from quadlink.logs.tlog_writer import TlogWriter

    vehicle, gcs = (
        mav.MAVLink(None, srcSystem=3, srcComponent=1),
        mav.MAVLink(None, srcSystem=255, srcComponent=190),
    )
    path = tmp_path / "minimal.tlog"
    with TlogWriter(path) as log:
        for k in range(500):  # 10 s at 50 Hz, climbing at 0.5 m/s
            t = 1.7e9 + k * 0.02
            if k % 50 == 0:
                hb = mav.MAVLink_heartbeat_message(2, 12, 1 | 128, (6 << 16), 4, 3)
                log.write(hb.pack(vehicle), t)
            pos = mav.MAVLink_local_position_ned_message(k * 20, 1.0, 2.0, -0.01 * k, 0.0, 0.0, -0.5)
            log.write(pos.pack(vehicle), t)
            sp = mav.MAVLink_set_attitude_target_message(0, 3, 1, 128, [1, 0, 0, 0], 0.1, 0, 0, 0.5)
            log.write(sp.pack(gcs), t + 0.001)
    code, doc = _replay(str(path), "--out", str(tmp_path / "r"))
    assert code == 0
    from quadlink.replay.load import read_logs
    from quadlink.replay.rebuild import rebuild

    track = rebuild(read_logs([path]), None).members[0].track
    assert len(track.t) == 500 and track.pos[-1][2] == pytest.approx(4.99, abs=1e-5)  # z up
    assert doc["link"]["sysid3"]["setpoints"]["count"] == 0  # rates only: no attitude to show
    assert doc["link"]["sysid3"]["telemetry"]["rate_hz"] == pytest.approx(50.0)
    assert doc["modes_s"]["sysid3"]["OFFBOARD"] == pytest.approx(10.0, abs=0.05)
    assert (tmp_path / "r" / "trajectory_3d.png").exists() and not (tmp_path / "r" / "attitude.png").exists()
