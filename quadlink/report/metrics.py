"""Flight metrics from error time series, in the one shape ``sim``, ``fly`` and ``replay`` write.

All inputs are arrays sampled at times t (m,) [s]: errors (m, n, 3) [m] (the leader's
tracking error xi_d - xi, each follower's formation error), vehicle by vehicle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


# Bits of the per-sample limit flags (the inverter's TILT_LIMITED, THRUST_LIMITED, and the
# rotors' saturation): time spent with each active is reported per vehicle.
LIMIT_BITS = {"tilt": 1, "thrust": 2, "rotors": 4}


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def settle_time(t: Array, norm: Array, t_event: float, threshold: float) -> float | None:
    """Time after t_event at which norm enters and stays below threshold until the end of
    the samples given; 0 if it never rose above, None if it never settles."""
    above = np.nonzero(norm >= threshold)[0]
    if above.size == 0:
        return 0.0
    last = int(above[-1])
    if last + 1 >= t.size:
        return None
    return float(t[last + 1] - t_event)


def event_metrics(
    t: Array,
    err: Array,
    events: Sequence[float],
    threshold: float,
    unit: str = "m",
    leads: Sequence[float] | None = None,
) -> list[dict[str, Any]]:
    """Peak and settling per disturbance event; the window runs to the next event.

    err is (m, 3) for one vehicle. Keys: t_s, peak_abs_<unit> [3], peak_norm_<unit>, settle_s.
    leads[k] [s] is how long before events[k] its disturbance already acts (a Gaussian pulse
    centred on its event rises 3 widths before it): the previous window closes that early,
    so the next disturbance's rise is not read as the previous one failing to settle.
    """
    out: list[dict[str, Any]] = []
    if not events:
        return out  # a flight with no disturbances (any real one) has no events
    ends = [*[e - (leads[k] if leads else 0.0) for k, e in enumerate(events)][1:], math.inf]
    norm = np.linalg.norm(err, axis=1)
    for t0, t1 in zip(events, ends, strict=True):
        w = (t >= t0) & (t < max(t1, t0))
        if not np.any(w):
            continue
        out.append(
            {
                "t_s": float(t0),
                f"peak_abs_{unit}": [float(x) for x in np.max(np.abs(err[w]), axis=0)],
                f"peak_norm_{unit}": float(np.max(norm[w])),
                "settle_s": settle_time(t[w], norm[w], t0, threshold),
            }
        )
    return out


def vehicle_metrics(
    t: Array,
    err: Array,
    role: str,
    events: Sequence[float],
    *,
    steady_window_s: float,
    settle_threshold_m: float,
    tilt: Array | None = None,
    att_err: Array | None = None,
    att_threshold_rad: float = 0.01,
    leads: Sequence[float] | None = None,
    flags: Array | None = None,
    dt: float | None = None,
) -> dict[str, Any]:
    """Metrics of one vehicle: err (m, 3), tilt (m,) [rad], att_err (m, 3) [rad]."""
    steady = t >= (t[-1] - steady_window_s) if t.size else np.zeros(0, dtype=bool)
    e_steady = np.abs(err[steady])
    m: dict[str, Any] = {
        "role": role,
        "rms_m": [float(x) for x in np.sqrt(np.mean(err**2, axis=0))],
        "steady_mean_abs_m": [float(x) for x in e_steady.mean(axis=0)],
        "steady_mean_norm_m": float(np.linalg.norm(err[steady], axis=1).mean()),
        "max_abs_m": [float(x) for x in np.max(np.abs(err), axis=0)],
        "max_tilt_rad": _finite_or_none(float(np.max(tilt))) if tilt is not None and tilt.size else None,
        "events": event_metrics(t, err, events, settle_threshold_m, leads=leads),
    }
    if flags is not None and dt is not None:
        bits = flags.astype(np.int64)
        m["limit_active_s"] = {
            name: float(np.count_nonzero(bits & bit) * dt) for name, bit in LIMIT_BITS.items()
        }
    if att_err is not None:
        m["att_steady_mean_abs_rad"] = [float(x) for x in np.abs(att_err[steady]).mean(axis=0)]
        m["att_events"] = event_metrics(t, att_err, events, att_threshold_rad, unit="rad", leads=leads)
    return m


def summary_rows(metrics: dict[str, Any]) -> list[list[str]]:
    """A table (header first) of the per-vehicle figures people look at."""
    events = sorted({e["t_s"] for v in metrics["vehicles"].values() for e in v.get("events", [])})
    head = ["vehicle", "role", "steady |e| [mm]", "max tilt [deg]"]
    head += [f"peak@{t:g}s [mm]" for t in events] + [f"settle@{t:g}s [s]" for t in events]
    rows = [head]
    for name, v in metrics["vehicles"].items():
        if "steady_mean_norm_m" not in v:  # flew no ticks (lost before the mission began)
            rows.append([name, v["role"], "-", "-"] + ["-"] * (2 * len(events)))
            continue
        by_t = {e["t_s"]: e for e in v["events"]}
        tilt = v.get("max_tilt_rad")
        row = [
            name,
            v["role"],
            f"{1000 * v['steady_mean_norm_m']:.3f}",
            "-" if tilt is None else f"{math.degrees(tilt):.1f}",
        ]
        row += [f"{1000 * by_t[t]['peak_norm_m']:.1f}" if t in by_t else "-" for t in events]
        row += [
            "never"
            if t in by_t and by_t[t]["settle_s"] is None
            else (f"{by_t[t]['settle_s']:.2f}" if t in by_t else "-")
            for t in events
        ]
        rows.append(row)
    return rows


def format_table(rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = [
        "  ".join(
            c.rjust(w) if j >= 2 else c.ljust(w) for j, (c, w) in enumerate(zip(r, widths, strict=True))
        )
        for r in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
