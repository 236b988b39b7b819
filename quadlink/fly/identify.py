"""``attitude.identify``: each vehicle's attitude response measured in flight, after the
take-off and before the mission, so that ``gains: auto`` slows the outer loops for the
vehicle as it flies today (its battery, its payload), not for a config's guess.

The test is ``quadlink characterize``'s (``steptest``), made small: from a hover, roll and
then pitch go 0 -> +A -> 0 -> -A -> 0 (A = IDENT_ANGLE_DEG, each held IDENT_HOLD_S) while the
height is held; the record is fitted with a first order behind a dead time. It is bounded in
angle and time (about 7 s), watched (attitude past the step, sinking), and logged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..control.gain_rule import ResponseModel
from .steptest import (
    HeightHold,
    Options,
    Samples,
    Segment,
    StepRecord,
    analyse,
    model_of,
    plan,
    safety_problem,
    setpoint_of,
)

IDENT_ANGLE_DEG = 3.0
IDENT_HOLD_S = 0.8  # longer than the slowest real response needs to settle within 10 % (0.46 s)
FIT_RMS_MAX = 0.3  # of the step: a worse fit is no model (the config's is flown instead)


@dataclass
class Identification:
    """One vehicle's test, clocked by its telemetry's stamps [s]."""

    hover_throttle: float
    z_ref_m: float
    yaw_rad: float
    segments: list[Segment] = field(
        default_factory=lambda: plan(
            Options("", angle_rad=math.radians(IDENT_ANGLE_DEG), steps=1, hold_s=IDENT_HOLD_S)
        )
    )
    t0_s: float | None = None
    samples: Samples = field(default_factory=Samples)
    steps: list[StepRecord] = field(default_factory=list)
    problem: str = ""
    _last_t: float | None = None
    _height: HeightHold | None = None
    _index: int = -1

    @property
    def duration_s(self) -> float:
        return self.segments[-1].end_s

    def done(self, t_s: float) -> bool:
        return self.t0_s is not None and t_s - self.t0_s >= self.duration_s

    def step(
        self, t_s: float, euler_enu_flu: np.ndarray, z_m: float, vz_m_s: float
    ) -> tuple[np.ndarray, float]:
        """Record the telemetry of vehicle time t_s; the setpoint to answer it with
        ((roll, pitch, yaw) [rad] ENU/FLU, normalized thrust). Sets ``problem`` to stop."""
        if self.t0_s is None:
            self.t0_s, self._height = t_s, HeightHold(self.hover_throttle, self.z_ref_m)
        assert self._height is not None
        self.samples.t_s.append(t_s)
        self.samples.roll.append(float(euler_enu_flu[0]))
        self.samples.pitch.append(float(euler_enu_flu[1]))
        if not self.problem:
            self.problem = safety_problem(euler_enu_flu, math.radians(IDENT_ANGLE_DEG), z_m, self.z_ref_m)
        seg = self._segment(t_s - self.t0_s)
        roll, pitch = setpoint_of(seg)
        dt = 0.0 if self._last_t is None else t_s - self._last_t
        self._last_t = t_s
        cos_tilt = math.cos(euler_enu_flu[0]) * math.cos(euler_enu_flu[1])
        thrust = self._height.thrust(dt, z_m, vz_m_s, cos_tilt)
        return np.array([roll, pitch, self.yaw_rad]), thrust

    def _segment(self, t_test: float) -> Segment | None:
        i = next((k for k, s in enumerate(self.segments) if s.start_s <= t_test < s.end_s), None)
        if i is None:
            return None
        if i != self._index:
            self._index = i
            seg = self.segments[i]
            if seg.axis is not None and self.t0_s is not None:
                self.steps.append(StepRecord(seg, self.t0_s + t_test))  # the changed setpoint's time
        return self.segments[i]

    def model(self) -> tuple[ResponseModel | None, str]:
        """(the fitted response, one line saying what was measured), or (None, why not)."""
        if self.t0_s is None:
            return None, "no telemetry during the test"
        results = analyse(self.samples, self.steps, self.t0_s + self.duration_s)
        fits = [r.fit for r in results if r.fit is not None]
        angle = math.radians(IDENT_ANGLE_DEG)
        if not fits or any(not math.isfinite(f.rms) or f.rms > FIT_RMS_MAX * angle for f in fits):
            return None, "the record fits no first order behind a dead time"
        lt = model_of(results)
        if lt is None:
            return None, "no model"
        dead, tau = lt
        how = ", ".join(
            f"{r.axis} {r.fit.dead_time_s * 1e3:.0f} ms + {r.fit.time_constant_s:.3f} s"
            for r in results
            if r.fit
        )
        return ResponseModel(dead, tau), f"attitude response {how}"
