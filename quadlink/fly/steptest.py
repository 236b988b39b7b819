"""The step test of ``quadlink characterize`` as pure decisions (DESIGN.md s6): its options,
its plan, the thrust that holds the height, the safety watch's verdict, and the analysis of
the record into the reference table and an FOPDT model. No I/O and no clock: the test's
IO loop (``quadlink.fly.characterize``) calls these, and tests call them without sockets.

Angles are ENU/FLU Euler roll and pitch [rad]; times are the vehicle's clock [s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..control.constants import GRAVITY
from ..control.response import (
    FopdtFit,
    StepMetrics,
    SummaryRow,
    fit_fopdt,
    fopdt_from_step_metrics,
    measure_step,
    summarize,
)
from ..errors import QuadlinkError

AXES = ("roll", "pitch")
MAX_ANGLE_DEG = 20.0
MAX_STEPS = 10
HOLD_RANGE_S = (0.5, 5.0)  # a hold must outlast the slowest real response (0.46 s within 10 %)
TAKEOFF_RANGE_M = (1.0, 30.0)
PAST_STEP_RAD = math.radians(10.0)  # the watch: attitude beyond the step by more than this
SINK_LIMIT_M = 1.5  # the watch: this far below the height the test began at
BASELINE_S = 0.2  # the level before a step is the measured mean over this long before it
# The height hold: hover thrust over cos(tilt), corrected by a gentle PID on height so that a
# hover throttle a few percent off (ArduPilot's MOT_THST_HOVER says 0.39 where it hovers at
# 0.36) neither climbs nor sinks through the test. Its poles sit near 1 rad/s, far below the
# attitude loop's, and its correction is bounded to +-20 % of hover.
HEIGHT_KP = 1.0  # 1/s^2
HEIGHT_KD = 1.6  # 1/s
HEIGHT_KI = 0.3  # 1/s^3
HEIGHT_TRIM_MAX = 0.2  # fraction of hover thrust
CONNECT_TIMEOUT_S = 15.0


# ---------------------------------------------------------------------- options
@dataclass(frozen=True)
class Options:
    """The command's options, checked (``validate``); SI inside (radians, seconds, metres)."""

    url: str
    autopilot: str = "auto"  # auto | px4 | ardupilot
    sysid: int | None = None
    angle_rad: float = math.radians(10.0)
    steps: int = 2  # cycles 0 -> +A -> 0 -> -A -> 0 per axis
    axes: tuple[str, ...] = AXES
    hold_s: float = 1.0
    takeoff_alt_m: float | None = None
    hover_throttle: float | None = None
    out: Path | None = None
    tlog: Path | None = None
    connect_timeout_s: float = CONNECT_TIMEOUT_S

    def validate(self) -> None:
        """Raises QuadlinkError naming the option and what it expects."""
        deg = math.degrees(self.angle_rad)
        if not (math.isfinite(deg) and 0.0 < deg <= MAX_ANGLE_DEG + 1e-9):
            raise QuadlinkError(
                f"--angle-deg: expected a step of more than 0 and at most 20 degrees, got {deg:g}"
            )
        if not 1 <= self.steps <= MAX_STEPS:
            raise QuadlinkError(f"--steps: expected 1 to {MAX_STEPS} cycles per axis, got {self.steps}")
        lo, hi = HOLD_RANGE_S
        if not (math.isfinite(self.hold_s) and lo <= self.hold_s <= hi):
            raise QuadlinkError(f"--hold-s: expected {lo:g} to {hi:g} seconds, got {self.hold_s:g}")
        if not self.axes or len(set(self.axes)) != len(self.axes) or not set(self.axes) <= set(AXES):
            raise QuadlinkError(f"--axes: expected roll, pitch or roll,pitch, got {','.join(self.axes)!r}")
        if self.takeoff_alt_m is not None:
            lo, hi = TAKEOFF_RANGE_M
            if not (math.isfinite(self.takeoff_alt_m) and lo <= self.takeoff_alt_m <= hi):
                raise QuadlinkError(
                    f"--takeoff: expected a height of {lo:g} to {hi:g} m above the ground, "
                    f"got {self.takeoff_alt_m:g}"
                )
        if self.hover_throttle is not None and not 0.05 < self.hover_throttle < 0.95:
            raise QuadlinkError(
                f"--hover-throttle: expected a normalized thrust 0.05-0.95, got {self.hover_throttle:g}"
            )
        if self.sysid is not None and not 1 <= self.sysid <= 255:
            raise QuadlinkError(f"--sysid: expected a system id 1-255, got {self.sysid}")
        if not (math.isfinite(self.connect_timeout_s) and self.connect_timeout_s > 0):
            raise QuadlinkError(f"--connect-timeout: expected seconds > 0, got {self.connect_timeout_s:g}")
        for option, path in (("--out", self.out), ("--tlog", self.tlog)):
            if path is not None and not path.parent.is_dir():
                raise QuadlinkError(f"{option} {path}: expected a file in an existing folder")


# ---------------------------------------------------------------------- the plan
@dataclass(frozen=True)
class Segment:
    """One held attitude of the test: ``axis`` at ``target_rad`` (the other axis level) from
    ``start_s`` (test time, vehicle clock) for ``duration_s``. axis None: level."""

    axis: str | None
    target_rad: float
    before_rad: float  # what this axis was commanded before: the step is before -> target
    start_s: float
    duration_s: float
    label: str

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


def plan(opts: Options) -> list[Segment]:
    """The test: a level hold (the first step's baseline), then per axis ``steps`` cycles of
    0 -> +A -> 0 -> -A -> 0. Every other cycle starts with -A: a cycle leaves the vehicle
    moving nowhere but displaced (about g tan A hold^2 x 2), and the next one brings it back."""
    a, hold = opts.angle_rad, opts.hold_s
    out = [Segment(None, 0.0, 0.0, 0.0, hold, "level")]
    for axis in opts.axes:
        before = 0.0
        for k in range(opts.steps):
            sign = 1.0 if k % 2 == 0 else -1.0
            for target in (sign * a, 0.0, -sign * a, 0.0):
                label = f"{axis} cycle {k + 1}/{opts.steps}: {_deg(target)}"
                out.append(Segment(axis, target, before, out[-1].end_s, hold, label))
                before = target
    return out


def _deg(angle_rad: float) -> str:
    return f"{math.degrees(angle_rad):+.3g} deg" if angle_rad else "0 deg"


def drift_m(opts: Options) -> float:
    """How far one cycle carries the vehicle sideways, drag neglected [m]."""
    return GRAVITY * math.tan(opts.angle_rad) * opts.hold_s**2 * 2.0


def setpoint_of(segment: Segment | None) -> tuple[float, float]:
    """(roll, pitch) commanded in a segment [rad], ENU/FLU."""
    if segment is None or segment.axis is None:
        return 0.0, 0.0
    return (segment.target_rad, 0.0) if segment.axis == "roll" else (0.0, segment.target_rad)


# ---------------------------------------------------------------------- pure decisions
@dataclass
class HeightHold:
    """Thrust that holds the height z_ref_m: hover over cos(tilt), plus a bounded PID trim."""

    hover: float
    z_ref_m: float
    integral: float = 0.0  # fraction of hover

    def thrust(self, dt_s: float, z_m: float | None, vz_m_s: float | None, cos_tilt: float) -> float:
        trim = 0.0
        if z_m is not None and vz_m_s is not None:
            ez = self.z_ref_m - z_m
            lim = HEIGHT_TRIM_MAX
            self.integral = float(np.clip(self.integral + HEIGHT_KI * ez * dt_s / GRAVITY, -lim, lim))
            trim = float(np.clip((HEIGHT_KP * ez - HEIGHT_KD * vz_m_s) / GRAVITY + self.integral, -lim, lim))
        return float(min(0.95, self.hover * (1.0 + trim) / max(cos_tilt, 0.5)))


def safety_problem(euler_enu_flu: np.ndarray, angle_rad: float, z_m: float | None, z_start_m: float) -> str:
    """Why the test must stop now, or "" (attitude past the step, or sinking)."""
    limit = angle_rad + PAST_STEP_RAD
    for name, value in zip(AXES, euler_enu_flu[:2], strict=True):
        if abs(float(value)) > limit:
            return (
                f"{name} {math.degrees(float(value)):+.1f} deg is more than "
                f"{math.degrees(PAST_STEP_RAD):.0f} deg past the {math.degrees(angle_rad):g} deg step"
            )
    if z_m is not None and z_m < z_start_m - SINK_LIMIT_M:
        return f"sank {z_start_m - z_m:.2f} m below where the test began (limit {SINK_LIMIT_M:g} m)"
    return ""


# ---------------------------------------------------------------------- the record
@dataclass
class Samples:
    """ATTITUDE as recorded: vehicle time [s], roll and pitch [rad] ENU/FLU."""

    t_s: list[float] = field(default_factory=list)
    roll: list[float] = field(default_factory=list)
    pitch: list[float] = field(default_factory=list)

    def arrays(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        return np.array(self.t_s), {"roll": np.array(self.roll), "pitch": np.array(self.pitch)}


@dataclass(frozen=True)
class StepRecord:
    segment: Segment
    t_step_s: float  # vehicle time the changed setpoint was sent


@dataclass
class AxisResult:
    axis: str
    metrics: list[StepMetrics]  # the steps that gave figures
    steps: int  # steps flown
    rows: list[SummaryRow]
    fit: FopdtFit | None
    cross_check: tuple[float, float] | None  # (L, tau) from the median step's figures


def analyse(samples: Samples, steps: list[StepRecord], t_end_s: float) -> list[AxisResult]:
    """Every step measured, and an FOPDT fitted per axis to its commanded-vs-measured record."""
    t, y = samples.arrays()
    out = []
    for axis in AXES:
        mine = [s for s in steps if s.segment.axis == axis]
        if not mine:
            continue
        metrics = []
        for s in mine:
            nxt = [o.t_step_s for o in steps if o.t_step_s > s.t_step_s]
            end = min(nxt) if nxt else t_end_s
            m = measure_step(
                t, y[axis], s.t_step_s, _level_before(t, y[axis], s), s.segment.target_rad, t_end_s=end
            )
            if m is not None:
                metrics.append(m)
        out.append(
            AxisResult(
                axis,
                metrics,
                len(mine),
                summarize(metrics),
                _fit(t, y[axis], mine, steps, t_end_s),
                _cross(metrics),
            )
        )
    return out


def _level_before(t: np.ndarray, y: np.ndarray, s: StepRecord) -> float:
    window = (t >= s.t_step_s - BASELINE_S) & (t < s.t_step_s)
    return float(np.mean(y[window])) if np.count_nonzero(window) >= 3 else s.segment.before_rad


def _fit(
    t: np.ndarray, y: np.ndarray, mine: list[StepRecord], steps: list[StepRecord], t_end_s: float
) -> FopdtFit | None:
    """The axis's FOPDT over its own part of the test: from a hold before its first step to
    the next axis's first step; the command as it was sent (held from each step's time)."""
    start = mine[0].t_step_s - mine[0].segment.duration_s
    later = [
        s.t_step_s for s in steps if s.t_step_s > mine[-1].t_step_s and s.segment.axis != mine[0].segment.axis
    ]
    end = min(later) if later else t_end_s
    window = (t >= start) & (t < end)
    t_u = np.array([start, *(s.t_step_s for s in mine)])
    u = np.array([mine[0].segment.before_rad, *(s.segment.target_rad for s in mine)])
    try:
        return fit_fopdt(t[window], u, y[window], t_u_s=t_u)
    except ValueError:
        return None


def _cross(metrics: list[StepMetrics]) -> tuple[float, float] | None:
    valid = [m for m in metrics if m.valid]
    if not valid:
        return None
    pairs = np.array([fopdt_from_step_metrics(m) for m in valid])
    return float(np.median(pairs[:, 0])), float(np.median(pairs[:, 1]))


def model_of(results: list[AxisResult]) -> tuple[float, float] | None:
    """(dead_time_s, time_constant_s) for the flight config: the slower axis's (the largest
    of each over the axes), so that gains derived from it hold on the faster axis too."""
    fits = [r.fit for r in results if r.fit is not None and math.isfinite(r.fit.time_constant_s)]
    if not fits:
        return None
    return max(f.dead_time_s for f in fits), max(f.time_constant_s for f in fits)


def table_lines(results: list[AxisResult]) -> list[str]:
    """The reference table (DESIGN.md s6): per axis the min-max over its steps."""
    head = ["axis", "steps", "dead time", "10-90 % rise", "overshoot", "within 10 %"]
    rows = [[r.axis, f"{len(r.metrics)}/{r.steps}", *(row.text() for row in r.rows)] for r in results]
    widths = [max(len(x) for x in col) for col in zip(head, *rows, strict=True)]
    return [
        "  ".join(x.ljust(w) for x, w in zip(line, widths, strict=True)).rstrip() for line in [head, *rows]
    ]


def model_lines(results: list[AxisResult]) -> list[str]:
    out = []
    for r in results:
        if r.fit is None:
            out.append(f"{r.axis}: no model (the record could not be fitted)")
            continue
        f = r.fit
        line = (
            f"{r.axis}: dead time {f.dead_time_s * 1e3:.0f} ms, time constant {f.time_constant_s:.3f} s, "
            f"gain {f.gain:.2f}, rms {math.degrees(f.rms):.2f} deg"
        )
        if r.cross_check is not None:
            line += f" (from the step figures: {r.cross_check[0] * 1e3:.0f} ms, {r.cross_check[1]:.3f} s)"
        out.append(line)
    return out


def yaml_snippet(results: list[AxisResult], vehicle: str, opts: Options, when: str) -> str:
    """The flight config's ``attitude`` section, with the table as a comment."""
    model = model_of(results)
    assert model is not None
    lines = [
        f"# quadlink characterize, {when}: {vehicle}",
        f"# {math.degrees(opts.angle_rad):g} deg steps, {opts.steps} cycle(s) per axis, "
        f"each level held {opts.hold_s:g} s",
        *(f"#   {line}" for line in table_lines(results)),
        "# first-order-plus-dead-time fits (tau y' + y = K u(t - L)):",
        *(f"#   {line}" for line in model_lines(results)),
        "# the model below is the slower axis's (the largest dead time and time constant)",
        "attitude:",
        "  loop: autopilot",
        "  model:",
        f"    dead_time_s: {model[0]:.3f}",
        f"    time_constant_s: {model[1]:.3f}",
    ]
    return "\n".join(lines) + "\n"
