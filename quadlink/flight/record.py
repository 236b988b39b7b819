"""What a flight recorded, tick by tick, and its metrics in ``quadlink sim``'s shape.

Errors are computed from what the vehicles reported (not from the predicted states the laws
saw): the leader's tracking error xi_d - xi at its telemetry's time, each follower's
formation error against the leader's reported state at the same time.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..config import Scenario
from ..metrics import vehicle_metrics

Array = NDArray[np.float64]


@dataclass
class Track:
    t: list[float] = field(default_factory=list)
    err: list[Array] = field(default_factory=list)
    tilt: list[float] = field(default_factory=list)
    flags: list[int] = field(default_factory=list)
    att_err: list[Array] = field(default_factory=list)

    def add(self, t: float, err: Array, tilt: float, flags: int, att_err: Array) -> None:
        self.t.append(t)
        self.err.append(err)
        self.tilt.append(tilt)
        self.flags.append(flags)
        self.att_err.append(att_err)


def metrics_document(
    s: Scenario,
    names: list[str],
    roles: list[str],
    tracks: list[Track],
    extra: dict[str, Any],
    scenario_offset_s: float = 0.0,
) -> dict[str, Any]:
    """scenario_offset_s: when the simulator's disturbance clock started, in mission time (its
    events are that much later on the mission clock)."""
    events = s.disturbances.event_times() if s.flight.sim is not None else []
    events = [e + scenario_offset_s for e in events]
    leads = s.disturbances.event_leads() if s.flight.sim is not None else []
    vehicles: dict[str, Any] = {}
    longest = 0.0
    for name, role, tr in zip(names, roles, tracks, strict=True):
        if len(tr.t) < 2:
            vehicles[name] = {"role": role, "samples": len(tr.t)}
            continue
        t = np.array(tr.t)
        longest = max(longest, float(t[-1]))
        err = np.array(tr.err)
        m = vehicle_metrics(
            t,
            err,
            role,
            events,
            steady_window_s=s.metrics.steady_window_s,
            settle_threshold_m=s.metrics.settle_threshold_m,
            tilt=np.array(tr.tilt),
            att_err=np.array(tr.att_err) if role == "leader" else None,
            leads=leads,
            flags=np.array(tr.flags, dtype=np.float64),
            dt=float(np.median(np.diff(t))),
        )
        m["samples"] = len(tr.t)
        vehicles[name] = m
    return {
        "controller": s.controller,
        "disturbance": s.disturbances.preset if s.flight.sim is not None else None,
        "followers": s.followers_model,
        "duration_s": longest,
        "scenario_duration_s": s.duration_s,
        "config": s.source,
        "gains": s.gains_profile,
        "rates_hz": {"outer": s.rates.outer_hz, "attitude": s.rates.attitude_hz, "plant": s.rates.plant_hz},
        "events_s": events,
        **extra,
        "vehicles": vehicles,
    }
