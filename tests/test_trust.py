"""What a link says is untrusted (quadlink.mavlink.trust): the stamp clock, the physics checks,
the estimator-reset rule and the two-talker detection, on numbers; then the session and the
replay judging one stream of real pymavlink-encoded positions alike."""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from quadlink.logs.flightlog import Kinematic
from quadlink.mavlink.link import Link
from quadlink.mavlink.session import Session
from quadlink.mavlink.trust import (
    AHEAD_MS,
    JUMP_MS,
    RESET_SAMPLES,
    WRAP_MS,
    PositionGate,
    SenderTracks,
    StampTrack,
    implausible_attitude,
    implausible_position,
)
from quadlink.replay.rebuilt import taken_positions

Z3 = np.zeros(3)


def _verdicts(stamps: list[int]) -> list[str]:
    track = StampTrack()
    return [track.accept(s)[0] for s in stamps]


def test_stamps_new_old_and_the_wrap() -> None:
    assert _verdicts([100, 120, 120, 110, 140]) == ["new", "new", "old", "old", "new"]
    track = StampTrack()
    track.accept(WRAP_MS - 10)
    verdict, u = track.accept(5)  # the uint32 wrap after 49.7 days: ahead, not a reboot
    assert verdict == "new" and u == WRAP_MS + 5


def test_one_bad_stamp_moves_no_clock() -> None:
    track = StampTrack()
    for s in (1000, 1020, 1040):
        track.accept(s)
    assert track.accept(900_000)[0] == "held"
    assert track.accept(1060) == ("new", 1060)  # the jump was not confirmed: an outlier
    assert track.outliers == 1 and track.last_outlier == 900_000 and track.last == 1060


def test_a_reboot_and_a_resumed_link_are_confirmed_by_the_next_stamp() -> None:
    assert _verdicts([50_000, 50_020, 300, 320, 340]) == ["new", "new", "held", "reboot", "new"]
    assert _verdicts([1000, 1000 + JUMP_MS + 500, 1000 + JUMP_MS + 520]) == ["new", "held", "resumed"]


def test_a_stamp_forged_a_second_ahead_moves_no_clock() -> None:
    """Within the 2 s a reboot is told by, but far beyond a stream's period: held, and the
    genuine stream that goes on refuses it as an outlier."""
    track = StampTrack()
    for s in (1000, 1020):
        track.accept(s)
    assert track.accept(1020 + AHEAD_MS + 300)[0] == "held"
    assert track.accept(1040) == ("new", 1040) and track.outliers == 1


def test_a_slow_stream_loses_only_its_first_interval() -> None:
    """A ground station's 2 Hz LOCAL_POSITION_NED: 500 ms apart, beyond AHEAD_MS. The first
    interval is confirmed by the next stamp; from then on the stream's own period sets how
    far ahead a stamp may be (it used to refuse every other sample). A forged stamp far
    beyond that period is still held."""
    stamps = [1000 + 500 * k for k in range(8)]
    assert _verdicts(stamps) == ["new", "held", "resumed", *["new"] * 5]
    track = StampTrack()
    for s in stamps:
        track.accept(s)
    assert track.accept(stamps[-1] + 1900)[0] == "held"  # 3.8 periods ahead
    assert track.accept(stamps[-1] + 500) == ("new", stamps[-1] + 500) and track.outliers == 1


def test_forged_stamps_cannot_widen_the_window_they_pass() -> None:
    """A 50 Hz stream: a forged stamp 0.25 s ahead is within AHEAD_MS and taken, but does
    not move the period (a median of the newest intervals), so a second forged 0.6 s further
    ahead is held, not let through by a window the first one widened."""
    track = StampTrack()
    for s in range(1000, 1200, 20):
        track.accept(s)
    assert track.accept(1180 + 250)[0] == "new"
    assert track.accept(1430 + 600)[0] == "held"


def test_positions_beyond_physics_are_refused() -> None:
    prev = (1.0, Z3, Z3)
    assert implausible_position(np.array([math.nan, 0, 0]), Z3, prev, 1.02) == "not a finite number"
    assert "from its origin" in implausible_position(np.array([2e5, 0, 0]), Z3, None, 1.0)
    assert "speed" in implausible_position(Z3, np.array([0, 120.0, 0]), None, 1.0)
    assert "velocity change" in implausible_position(Z3, np.array([6.0, 0, 0]), prev, 1.02)
    assert "jump" in implausible_position(np.array([3.0, 0, 0]), Z3, prev, 1.02)


def test_a_hard_landing_and_a_hard_manoeuvre_are_believed() -> None:
    falling = (1.0, np.array([0, 0, 0.05]), np.array([0, 0, -2.5]))
    assert implausible_position(Z3, Z3, falling, 1.02) == ""  # stopped by the ground in one sample
    turning = (1.0, Z3, np.array([5.0, 0, 0]))
    v = np.array([5.0 - 40.0 * 0.1, 0, 0])  # 4 g for 0.1 s
    assert implausible_position(0.5 * (5.0 + v) * 0.1, v, turning, 1.1) == ""
    assert implausible_position(np.array([50.0, 0, 0]), Z3, (1.0, Z3, Z3), 2.0) == ""  # too far apart


def test_attitudes_beyond_physics_are_refused() -> None:
    assert implausible_attitude((1.0, 0.0, 0.0, 0.0), Z3) == ""
    assert "length" in implausible_attitude((0.5, 0.0, 0.0, 0.0), Z3)
    assert "length" in implausible_attitude((math.nan, 0.0, 0.0, 0.0), Z3)
    assert "rate" in implausible_attitude(None, np.array([0.0, 40.0, 0.0]))
    assert implausible_attitude(None, Z3, (math.nan, 0.0, 0.0)) == "not a finite number"
    assert "ranges" in implausible_attitude(None, Z3, (0.0, 1e6, 0.0))
    assert implausible_attitude(None, Z3, (math.pi, -math.pi / 2, -math.pi)) == ""
    assert implausible_attitude(None, np.array([0.0, math.inf, 0.0])) == "not a finite number"


def test_a_spike_is_refused_and_an_estimator_reset_taken() -> None:
    gate = PositionGate()
    assert gate.judge(0.0, Z3, Z3)[0] == "take"
    assert gate.judge(0.02, np.array([40.0, 0, 0]), Z3)[0] == "refuse"
    assert gate.judge(0.04, Z3, Z3)[0] == "take"  # the spike is forgotten
    jumped = np.array([0.0, 8.0, 0.0])
    verdicts = [gate.judge(0.06 + 0.02 * k, jumped, Z3)[0] for k in range(RESET_SAMPLES + 1)]
    assert verdicts == ["refuse"] * (RESET_SAMPLES - 1) + ["reset", "take"]


def test_one_talker_is_one_track_and_two_are_a_conflict() -> None:
    one = SenderTracks()
    seq, wall = 0, 0.0
    rng = np.random.default_rng(3)
    for _ in range(600):  # a lossy link: packets skip ahead, now and then one comes late
        seq = (seq + 1 + int(rng.integers(0, 3))) % 256
        wall += 0.01
        assert not one.see(seq if rng.random() > 0.05 else (seq - 1) % 256, wall)
    two = SenderTracks()
    hits = [two.see((k // 2) % 256 if k % 2 else (100 + k // 2) % 256, 0.01 * k) for k in range(400)]
    assert any(hits) and two.conflict


def _position_messages() -> list[bytes]:
    """A hover with one garbage sample, a duplicate, a late packet and a touchdown."""
    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = link.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, mav.MAV_STATE_ACTIVE)
    out = [hb.pack(link)]
    rows = [(20 * k, 0.0, 0.0, -1.0 + 0.01 * k, 0.0, 0.0, 0.5) for k in range(50)]
    rows[20] = (400, 0.0, 0.0, -1.0, 0.0, 30.0, 0.5)  # a 30 m/s velocity out of nowhere
    rows[30] = rows[29]  # logged twice
    rows[31], rows[32] = rows[32], rows[31]  # one came late
    rows[40] = (800, 0.0, 0.0, -0.6, 0.0, 0.0, 2.8)  # falling ...
    rows[41] = (820, 0.0, 0.0, -0.6, 0.0, 0.0, 0.0)  # ... and stopped
    for t, x, y, z, vx, vy, vz in rows:
        out.append(link.local_position_ned_encode(t, x, y, z, vx, vy, vz).pack(link))
    return out


def test_the_replay_takes_the_positions_the_session_took() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    link = Link(f"udpin:127.0.0.1:{port}")  # a real link the session owns; the frames go in by hand
    try:
        _judge_alike(Session("v", link, sysid=1))
    finally:
        link.close()


def _judge_alike(session: Session) -> None:
    parser = mav.MAVLink(None)
    stamps, pos, vel, taken = [], [], [], []
    for k, frame in enumerate(_position_messages()):
        m = parser.parse_buffer(frame)[0]
        before = session.telemetry.position
        session.handle(m, wall=0.02 * k)
        if m.get_type() != "LOCAL_POSITION_NED":
            continue
        if session.telemetry.position is not before:
            taken.append(len(stamps))
        stamps.append(float(m.time_boot_ms))
        pos.append((m.y, m.x, -m.z))
        vel.append((m.vy, m.vx, -m.vz))
    assert session.refused == {"LOCAL_POSITION_NED": 1}
    assert len(taken) == 50 - 3  # the spike, the duplicate and the late one
    kin = Kinematic(
        t_s=np.arange(len(stamps)) * 0.02,
        stamp_ms=np.array(stamps),
        pos_local_enu=np.array(pos),
        vel_enu=np.array(vel),
    )
    assert taken_positions(kin).tolist() == taken


@pytest.mark.parametrize("dt", [0.001, 0.02, 0.1])
def test_the_velocity_limit_grows_with_the_time_between_samples(dt: float) -> None:
    prev = (1.0, Z3, Z3)
    ok = np.array([100.0 * dt + 2.9, 0, 0])
    bad = np.array([100.0 * dt + 3.1, 0, 0])
    mid = lambda v: 0.5 * v * dt  # noqa: E731 - where that velocity carried it
    assert implausible_position(mid(ok), ok, prev, 1.0 + dt) == ""
    assert "velocity change" in implausible_position(mid(bad), bad, prev, 1.0 + dt)
