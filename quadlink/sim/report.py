"""From a ``SimResult`` to the metrics document (``metrics.json``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from quadlink.control.constants import GRAVITY
from quadlink.report.metrics import vehicle_metrics

from .runner import SimResult


def tilt_of(result: SimResult, row: int) -> np.ndarray:
    """Tilt from vertical [rad] over time: of the body for a quadrotor, and for a point-mass
    follower the tilt its commanded acceleration would need."""
    if row < result.extras.get("n_quads", len(result.names)):  # type: ignore[operator]
        eta = result.x[:, row, 6:9]
        return np.arccos(np.clip(np.cos(eta[:, 0]) * np.cos(eta[:, 1]), -1.0, 1.0))
    a = result.v[:, row]
    return np.arctan2(np.hypot(a[:, 0], a[:, 1]), a[:, 2] + GRAVITY)


def metrics_document(result: SimResult) -> dict[str, Any]:
    s = result.scenario
    events = s.disturbances.event_times()
    vehicles: dict[str, Any] = {}
    for i, (name, role) in enumerate(zip(result.names, result.roles, strict=True)):
        vehicles[name] = vehicle_metrics(
            result.t,
            result.err[:, i],
            role,
            events,
            steady_window_s=s.metrics.steady_window_s,
            settle_threshold_m=s.metrics.settle_threshold_m,
            tilt=tilt_of(result, i),
            att_err=result.att_err[:, i] if role == "leader" else None,
            leads=s.disturbances.event_leads(),
            flags=result.flags[:, i],
            dt=float(result.t[1] - result.t[0]) if result.t.size > 1 else None,
        )
    return {
        "controller": s.controller,
        "disturbance": s.disturbances.preset,
        "followers": s.followers_model,
        "duration_s": float(result.t[-1]) if result.t.size else 0.0,
        "scenario_duration_s": s.duration_s,
        "diverged": result.diverged,
        "interrupted": result.interrupted,
        "diverged_reason": result.diverged_reason or None,
        "diverged_at_s": result.diverged_at_s,
        "config": s.source,
        "gains": s.gains_profile,
        "rates_hz": {"outer": s.rates.outer_hz, "attitude": s.rates.attitude_hz, "plant": s.rates.plant_hz},
        "events_s": events,
        "wall_s": result.wall_s,
        "vehicles": vehicles,
    }
