"""What a link says is untrusted: the checks that decide whether a message may be believed.

* ``StampTrack``: a stream's time_boot_ms, unwrapped at 2^32 ms. A stamp that jumps (back
  more than 2 s: a reboot or garbage; ahead more than 0.3 s: a resumed link, a slow stream,
  or garbage) is refused until the next one confirms the new timeline; then it is a reboot,
  or a link that came back. One bad stamp thus moves no clock.
* ``implausible_position`` / ``implausible_attitude``: non-finite numbers, values beyond a
  quadrotor's physics (positions beyond 100 km of the origin, 100 m/s, a velocity change
  beyond 100 m/s^2 plus a touchdown's 3 m/s between two samples, a position that jumps away
  from where its velocity carried it, a quaternion far from unit length, 35 rad/s of body
  rate).
* ``PositionGate``: one stream of positions judged in order against the last believed one;
  refused positions that keep agreeing with one another are an estimator reset, taken. The
  flight loop and the replay both judge through it, so a replay takes what the flight took.
* ``SenderTracks``: MAVLink's per-sender sequence numbers. One talker counts up by one a
  packet (losses skip ahead, a late packet steps back once); two talkers with one system id
  interleave two counters, which shows as two tracks that both keep growing.

Pure decisions on numbers: the session calls them and counts what they refuse.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

WRAP_MS = 1 << 32  # time_boot_ms is a uint32 of milliseconds: it wraps after 49.7 days
JUMP_MS = 2000  # a stamp further back than this is a jump (a reboot?), to be confirmed ...
AHEAD_MS = 300  # ... and one further ahead than this (15 samples at 50 Hz) or than
AHEAD_PERIODS = 3  # this many of the stream's own intervals (a ground station's 1-2 Hz log):
# one forged stamp 0.3-2 s ahead would otherwise move the vehicle's clock, the mission's, and
# skip the checks that compare a position with the one before
POSITION_MAX_M = 1e5
SPEED_MAX_M_S = 100.0
ACCEL_MAX_M_S2 = 100.0  # between two samples: beyond a quadrotor in flight ...
TOUCHDOWN_M_S = 3.0  # ... plus a fall stopped by the ground within one sample (a hard landing)
JUMP_SLACK_M = 0.5  # a position may land this far (plus 10 m/s x dt) from where its velocity took it
QUAT_NORM_TOL = 0.05
EULER_SLACK = 0.01  # [rad] past +-pi (roll, yaw) and +-pi/2 (pitch): float32 rounding
RATE_MAX_RAD_S = 35.0  # 2000 deg/s: a gyro's full scale
RESET_SAMPLES = 25  # consecutive refused positions that agree with each other: an estimator reset


@dataclass
class StampTrack:
    """One stream's clock. ``accept(raw)`` -> (verdict, unwrapped ms): verdict is ``new``
    (take it), ``old`` (a duplicate or a late packet: ignore), ``held`` (a jump: not taken
    until the next stamp confirms it), ``reboot`` (the clock went back and the next stamp
    confirmed it: take it, a new timeline) or ``resumed`` (a forward jump, confirmed: take it,
    a link that came back or a reader that stalled). A held stamp that the next one does not
    confirm was an outlier: ``outliers`` counts them, ``last_outlier`` is the newest."""

    last: int | None = None
    epoch: int = 0
    pending: int | None = None  # a jump's stamp, waiting for the next to confirm it
    outliers: int = 0
    last_outlier: int | None = None
    # the newest intervals taken [ms]: their median (one forged stamp does not move it) is how
    # far apart the stream's stamps are
    steps: deque[int] = field(default_factory=lambda: deque(maxlen=8))

    def copy(self) -> StampTrack:
        """As ``dataclasses.replace(self)`` does (the intervals shared), at a tenth of its cost."""
        return StampTrack(self.last, self.epoch, self.pending, self.outliers, self.last_outlier, self.steps)

    def accept(self, raw_ms: int) -> tuple[str, int]:
        u = int(raw_ms) + self.epoch * WRAP_MS
        if self.last is None:
            self.last = u
            return "new", u
        if self.last - u > WRAP_MS // 2:  # the 2^32 ms wrap, not a jump back
            self.epoch += 1
            u += WRAP_MS
        d = u - self.last
        if self.pending is not None and u == self.pending:
            return "held", u  # the jump's stamp again (ATTITUDE beside ATTITUDE_QUATERNION)
        if self.pending is not None and 0 < u - self.pending <= JUMP_MS:
            back = self.pending < self.last
            self.steps.append(u - self.pending)
            self.pending = None
            self.last = u
            return ("reboot" if back else "resumed"), u
        if 0 < d <= self._ahead_ms():
            self._drop_pending()
            self.last = u
            self.steps.append(d)
            return "new", u
        if -JUMP_MS < d <= 0:
            return "old", u
        self._drop_pending()
        self.pending = u
        return "held", u

    def _drop_pending(self) -> None:
        if self.pending is not None:
            self.outliers += 1
            self.last_outlier = self.pending - self.epoch * WRAP_MS
            self.pending = None

    def _ahead_ms(self) -> int:
        if not self.steps:
            return AHEAD_MS
        period = sorted(self.steps)[len(self.steps) // 2]
        return min(JUMP_MS, max(AHEAD_MS, AHEAD_PERIODS * period))

    def reset(self) -> None:
        self.last, self.epoch, self.pending = None, 0, None
        self.steps.clear()


def implausible_position(pos: Array, vel: Array, prev: tuple[float, Array, Array] | None, t_s: float) -> str:
    """Why a local position (ENU [m], [m/s]) at vehicle time t_s cannot be believed, or "";
    prev: the last believed (t [s], pos, vel)."""
    # On floats, not arrays: this runs for every position report of every vehicle, and numpy's
    # per-call cost on 3-vectors is most of a fleet's loop (benchmarks/bench_fly.py --profile).
    px, py, pz = (float(c) for c in pos)
    vx, vy, vz = (float(c) for c in vel)
    if not all(map(math.isfinite, (px, py, pz, vx, vy, vz))):
        return "not a finite number"
    far = max(abs(px), abs(py), abs(pz))
    if far > POSITION_MAX_M:
        return f"a position {far:.3g} m from its origin"
    speed = math.hypot(vx, vy, vz)  # (hypot: inf where a sum of squares would overflow)
    if speed > SPEED_MAX_M_S:
        return f"a speed of {speed:.3g} m/s"
    if prev is None:
        return ""
    t0, p0, v0 = prev
    dt = t_s - t0
    if not 0.0 < dt <= 0.5:
        return ""  # too far apart to compare: the limits above are all there is
    (ax, ay, az), (bx, by, bz) = (float(c) for c in p0), (float(c) for c in v0)
    dv = math.hypot(vx - bx, vy - by, vz - bz)
    if dv > ACCEL_MAX_M_S2 * dt + TOUCHDOWN_M_S:
        return f"a velocity change of {dv:.3g} m/s in {dt * 1e3:.0f} ms"
    h = 0.5 * dt
    miss = math.hypot(px - (ax + h * (bx + vx)), py - (ay + h * (by + vy)), pz - (az + h * (bz + vz)))
    if miss > JUMP_SLACK_M + 10.0 * dt:
        return f"a jump of {miss:.3g} m from where its velocity took it"
    return ""


def implausible_attitude(
    q: tuple[float, float, float, float] | None,
    rates: Array,
    euler: tuple[float, float, float] | None = None,
) -> str:
    """Why an attitude (its quaternion, or ATTITUDE's roll, pitch, yaw [rad], and body rates
    [rad/s]) cannot be believed."""
    if euler is not None:
        roll, pitch, yaw = euler
        if not all(math.isfinite(x) for x in euler):
            return "not a finite number"
        if (
            abs(roll) > EULER_SLACK + math.pi
            or abs(yaw) > EULER_SLACK + math.pi
            or abs(pitch) > EULER_SLACK + math.pi / 2
        ):
            return f"roll, pitch, yaw {roll:.3g}, {pitch:.3g}, {yaw:.3g} rad outside their ranges"
    if q is not None:
        norm = math.sqrt(sum(c * c for c in q))
        if not math.isfinite(norm) or abs(norm - 1.0) > QUAT_NORM_TOL:
            return f"a quaternion of length {norm:.3g}"
    r = [float(c) for c in rates]
    if not all(map(math.isfinite, r)):
        return "not a finite number"
    fastest = max(map(abs, r))
    if fastest > RATE_MAX_RAD_S:
        return f"a body rate of {fastest:.3g} rad/s"
    return ""


@dataclass
class PositionGate:
    """One position stream's judge: ``judge(t, pos, vel)`` -> (verdict, why), verdict
    ``take``, ``reset`` (refused positions that agreed with one another for RESET_SAMPLES
    samples: an estimator that reset its position, a GPS glitch healed; taken) or ``refuse``."""

    believed: tuple[float, Array, Array] | None = None  # (t [s], pos, vel) last taken
    refused_run: list[tuple[float, Array, Array]] = field(default_factory=list)

    def judge(self, t_s: float, pos: Array, vel: Array) -> tuple[str, str]:
        why = implausible_position(pos, vel, self.believed, t_s)
        verdict = "take"
        if why:
            verdict = "reset" if self._reset(t_s, pos, vel) else "refuse"
        if verdict != "refuse":
            self.believed = (t_s, pos, vel)
        return verdict, why

    def _reset(self, t_s: float, pos: Array, vel: Array) -> bool:
        run = self.refused_run
        if run and implausible_position(pos, vel, run[-1], t_s):
            run.clear()
        run.append((t_s, pos, vel))
        if len(run) < RESET_SAMPLES or implausible_position(pos, vel, None, t_s):
            return False
        run.clear()
        return True

    def forget(self) -> None:
        """A new timeline (a reboot): nothing before it to compare with."""
        self.believed = None
        self.refused_run.clear()


@dataclass
class _Track:
    seq: int
    count: int
    first_wall: float
    last_wall: float


@dataclass
class SenderTracks:
    """The sequence numbers of one (system, component): how many talkers share it."""

    tracks: list[_Track] = field(default_factory=list)
    conflict: bool = False  # latched once two talkers were seen

    def see(self, seq: int, wall: float) -> bool:
        """Take one packet's sequence number; True when this shows a second talker."""
        if len(self.tracks) == 1:  # one sender counting on: what the general case would do
            t = self.tracks[0]
            if wall - t.last_wall < 2.0 and (seq - t.seq) % 256 <= 16:
                t.seq, t.count, t.last_wall = seq, t.count + 1, wall
                return False
        self.tracks = [t for t in self.tracks if wall - t.last_wall < 2.0]
        best = None
        for t in self.tracks:
            ahead = (seq - t.seq) % 256
            if ahead <= 16 and (best is None or ahead < (seq - best.seq) % 256):
                best = t
        if best is None:
            best = _Track(seq, 1, wall, wall)
            self.tracks.append(best)
        else:
            best.seq, best.count, best.last_wall = seq, best.count + 1, wall
        # A track just behind this one is the same counter come round (a burst lost, and the
        # counter wrapped onto an old track): one sender, merged.
        self.tracks = [t for t in self.tracks if t is best or (best.seq - t.seq) % 256 > 16]
        # Two counters both still counting: one jump of a single sender leaves its old track idle
        grown = [
            t
            for t in self.tracks
            if t.count >= 20 and t.last_wall - t.first_wall >= 0.5 and wall - t.last_wall < 0.5
        ]
        if len(grown) >= 2 and not self.conflict:
            self.conflict = True
            return True
        return False
