"""``limits:`` (what a setpoint may ask of a vehicle, and the thresholds of fly's verdict and
divergence watch) and ``metrics:`` (the thresholds of the metrics).

Keys::

    limits:  {max_tilt_deg: null, thrust_min_weight: 0, thrust_max_weight: 3,
              geofence_enu_m: {min: [x, y, z], max: [x, y, z]}, min_separation_m: 1,
              leader_tolerance_m: 0.5, formation_tolerance_m: 0.5, tolerance_time_s: 3,
              tilt_limit_share: 0.05, max_error_m: 10, max_speed_m_s: 15, max_altitude_m: null}
    metrics: {settle_threshold_m: 0.01, steady_window_s: 10, diverge_error_m: 100}
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from quadlink.config.node import Node, Vec3


@dataclass(frozen=True)
class LimitsConfig:
    max_tilt_rad: float  # pi/2 at most: thrust is never commanded pointing down
    thrust_min_weight: float  # multiples of the vehicle's hover thrust (m g)
    thrust_max_weight: float
    geofence_min_enu_m: Vec3 | None = None  # world box a setpoint may not leave (fly)
    geofence_max_enu_m: Vec3 | None = None
    min_separation_m: float = 1.0  # closest two vehicles may come (fly)
    # fly's verdict: an error above its tolerance for longer than tolerance_time_s is an event
    leader_tolerance_m: float = 0.5
    formation_tolerance_m: float = 0.5
    tolerance_time_s: float = 3.0
    tilt_limit_share: float = 0.05  # of the steady phase at the tilt limit: oscillating
    # fly's divergence watch: beyond any of these while flying our setpoints, a vehicle is held, then landed
    max_error_m: float = 10.0
    max_speed_m_s: float = 15.0
    max_altitude_m: float | None = None  # None: the geofence's top, else 120 m


@dataclass(frozen=True)
class MetricsConfig:
    settle_threshold_m: float = 0.01
    steady_window_s: float = 10.0
    diverge_error_m: float = 100.0


def read_limits(root: Node) -> LimitsConfig:
    node = root.child("limits")
    tilt = node.optional_number("max_tilt_deg")
    if tilt is not None and not 0.0 < tilt <= 90.0:
        node.fail(
            node.key("max_tilt_deg"),
            f"expected an angle in (0, 90] degrees or null (90: never upside down), got {tilt:g}",
        )
    lo, hi = _thrust_range(node)
    box_min, box_max = _geofence(node) if node.has("geofence_enu_m") else (None, None)
    separation = node.number("min_separation_m", 1.0, minimum=0.0)
    leader_tol = node.number("leader_tolerance_m", 0.5, positive=True)
    formation_tol = node.number("formation_tolerance_m", 0.5, positive=True)
    tol_time = node.number("tolerance_time_s", 3.0, minimum=0.0)
    share = node.number("tilt_limit_share", 0.05, minimum=0.0)
    if share > 1.0:
        node.fail(
            node.key("tilt_limit_share"), f"expected a share of the steady phase in [0, 1], got {share:g}"
        )
    max_error = node.number("max_error_m", 10.0, positive=True)
    max_speed = node.number("max_speed_m_s", 15.0, positive=True)
    max_alt = node.optional_number("max_altitude_m", positive=True)
    node.finish()
    return LimitsConfig(
        max_tilt_rad=math.radians(90.0 if tilt is None else tilt),
        thrust_min_weight=lo,
        thrust_max_weight=hi,
        geofence_min_enu_m=box_min,
        geofence_max_enu_m=box_max,
        min_separation_m=separation,
        leader_tolerance_m=leader_tol,
        formation_tolerance_m=formation_tol,
        tolerance_time_s=tol_time,
        tilt_limit_share=share,
        max_error_m=max_error,
        max_speed_m_s=max_speed,
        max_altitude_m=max_alt,
    )


def _thrust_range(node: Node) -> tuple[float, float]:
    """(thrust_min_weight, thrust_max_weight): the vehicle can always descend and climb."""
    lo = node.number("thrust_min_weight", 0.0, minimum=0.0)
    if lo >= 1.0:
        node.fail(
            node.key("thrust_min_weight"), f"expected less than 1 (the vehicle could not descend), got {lo:g}"
        )
    hi = node.number("thrust_max_weight", 3.0, positive=True)
    if hi <= lo:
        node.fail(node.key("thrust_max_weight"), f"expected more than thrust_min_weight ({lo:g}), got {hi:g}")
    return lo, hi


def _geofence(node: Node) -> tuple[Vec3, Vec3]:
    box = node.child("geofence_enu_m")
    box_min, box_max = box.vector("min"), box.vector("max")
    if not all(a < b for a, b in zip(box_min, box_max, strict=True)):
        box.fail(box.key("max"), f"expected every coordinate above min {list(box_min)}, got {list(box_max)}")
    box.finish()
    return box_min, box_max


def read_metrics(root: Node) -> MetricsConfig:
    m = root.child("metrics")
    metrics = MetricsConfig(
        settle_threshold_m=m.number("settle_threshold_m", 0.01, positive=True),
        steady_window_s=m.number("steady_window_s", 10.0, positive=True),
        diverge_error_m=m.number("diverge_error_m", 100.0, positive=True),
    )
    m.finish()
    return metrics
