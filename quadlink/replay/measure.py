"""A rebuilt flight's metrics in the shape ``quadlink sim`` and ``quadlink fly`` write, and
what only a log can tell: setpoint rate and jitter, link gaps, time in each mode.

With a config, errors are computed exactly as the flight computed them (``flight.record``);
a ``quadlink fly`` log without a config falls back on the positions its ticks aimed at (its
logged reference, float32); any other log without a config has no errors, only its tracks.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from quadlink.config.scenario import MetricsConfig, Scenario
from quadlink.fly.record import metrics_document
from quadlink.report.metrics import vehicle_metrics

from ..mavlink.codec import SIGNAL_FIELDS
from .rebuilt import Member, RebuiltFlight

Array = NDArray[np.float64]
_SIG = {name: k for k, name in enumerate(SIGNAL_FIELDS)}
GAP_MIN_S = 0.25  # a silence shorter than this is jitter, not a gap
VANISHED_S = 2.0  # silent this long before the log ends: the vehicle vanished


def metrics(f: RebuiltFlight, s: Scenario | None) -> dict[str, Any]:
    """metrics.json's document for a replayed log."""
    extra = _extra(f)
    if s is not None and f.mission_clock:
        names = [m.name for m in f.members]
        roles = [m.role for m in f.members]
        slots = [m.index - 1 for m in f.members]
        shift = (
            np.array([0.0, 0.0, s.flight.takeoff_altitude_m]) if s.flight.start == "takeoff" else np.zeros(3)
        )
        tracks = [m.track for m in f.members]
        joins = [m.join for m in f.members]
        doc = metrics_document(
            s,
            names,
            roles,
            tracks,
            extra,
            f.scenario_offset_s,
            shift,
            slots,
            f.reference(s),
            joins,
            f.frame_yaw,
        )
        doc["diverged"] = any(
            max(v.get("max_abs_m", [0.0])) > s.metrics.diverge_error_m for v in doc["vehicles"].values()
        )
        return doc
    return _without_config(f, extra)


def _without_config(f: RebuiltFlight, extra: dict[str, Any]) -> dict[str, Any]:
    cfg = MetricsConfig()
    vehicles: dict[str, Any] = {}
    for m in f.members:
        t, err = logged_errors(f, m)
        if t.size < 2:
            vehicles[m.name] = {"role": m.role, "samples": int(t.size), "sysid": m.sysid}
            continue
        tr = m.track
        v = vehicle_metrics(
            t,
            err,
            m.role,
            [],
            steady_window_s=cfg.steady_window_s,
            settle_threshold_m=cfg.settle_threshold_m,
            tilt=np.array(tr.tilt),
        )
        v["samples"] = int(t.size)
        v["errors_from"] = "the log's own reference (float32)"
        vehicles[m.name] = v
    longest = max((m.track.t[-1] for m in f.members if m.track.t), default=0.0)
    return {
        "controller": None,
        "disturbance": None,
        "followers": None,
        "duration_s": float(longest),
        "config": None,
        "events_s": [],
        **extra,
        "vehicles": vehicles,
    }


def logged_errors(f: RebuiltFlight, m: Member) -> tuple[Array, Array]:
    """(t, desired - reported) from a quadlink log's own ``ql_ctl`` desired positions."""
    q = f.log.quadlink
    sig = q.signals.get(m.index) if q is not None else None
    if sig is None or not m.track.t or sig.values.shape[1] <= _SIG["des_z_m"]:
        return np.zeros(0), np.zeros((0, 3))
    des = sig.values[m.tick_rows, _SIG["des_x_m"] : _SIG["des_z_m"] + 1]
    err = des - np.array(m.track.pos)
    ok = np.all(np.isfinite(err), axis=1)
    return np.array(m.track.t)[ok], err[ok]


def _extra(f: RebuiltFlight) -> dict[str, Any]:
    log = f.log
    end = max((sp[1] for m in f.members if (sp := m.log.span_s()) is not None), default=0.0)
    q = log.quadlink
    events = []
    if q is not None:
        events = [
            {"t_s": round(_event_time(f, t_log, name), 3), "vehicle": name, "what": what}
            for t_log, name, what, _seq in q.events
        ]
    texts = {
        m.name: [
            {"t_s": round(float(t), 3), "severity": x.severity, "text": x.text}
            for x, t in zip(
                m.log.texts, f.to_track_time(np.array([x.t_s for x in m.log.texts]), m), strict=True
            )
        ]
        for m in f.members
    }
    return {
        "flown": "replay",
        "texts": texts,
        "replayed_from": log.paths,
        "log_format": log.format,
        "log": dict(log.stats),
        "log_problems": list(log.problems),
        "events": events,
        "vehicles_lost": sorted({str(e["vehicle"]) for e in events if str(e["what"]).startswith("lost")}),
        "link": {m.name: link_stats(f, m, end) for m in f.members},
        "modes_s": {m.name: time_in_modes(f, m, end) for m in f.members},
    }


def _event_time(f: RebuiltFlight, t_log: float, name: str) -> float:
    """An event's mission time, through the telemetry of the vehicle it names (a lost leader's
    clock stops with its telemetry), or of whichever vehicle was still reporting then."""
    named = [m for m in f.members if m.name == name]
    alive = [m for m in f.members if m.log.kinematic.t_s.size and m.log.kinematic.t_s[-1] >= t_log]
    pick = [m for m in named if m in alive] or alive or named or f.members
    return float(f.to_track_time(np.array([t_log]), pick[0] if pick else None)[0])


def link_stats(f: RebuiltFlight, m: Member, log_end_s: float) -> dict[str, Any]:
    """Setpoint rate and jitter as logged (on the flight's clock: a lockstep flight's log is
    stamped in wall time, which runs slower), telemetry rate and gaps on the vehicle's own
    clock where its messages carry one, and whether it vanished before the log ended."""
    v = m.log
    out: dict[str, Any] = {"sysid": v.sysid, "autopilot": v.autopilot, "messages": v.messages}
    stamped = v.kinematic.stamp_ms.size > 0 and bool(np.all(np.isfinite(v.kinematic.stamp_ms)))
    clock = v.kinematic.stamp_ms * 1e-3 if stamped else f.to_track_time(v.kinematic.t_s, m)
    sent_t = f.to_track_time(v.sent.t_s, m)
    if f.mission_clock and m.track.t:
        # rates over the mission only: before it the loop compiles, connects and checks, and
        # the vehicle's clock may run free (a gap there is reported below, not as jitter)
        lo, hi = 0.0, m.track.t[-1]
        sent_t = sent_t[(sent_t >= lo) & (sent_t <= hi)]
        t_mission = f.sample_time(m, v.kinematic.t_s, v.kinematic.stamp_ms)
        tel_t = clock[(t_mission >= lo) & (t_mission <= hi)]
        out["rates_over"] = "mission"
    else:
        tel_t = clock
        out["rates_over"] = "log"
    out["setpoints"] = _rate(sent_t)
    out["telemetry"] = _rate(tel_t)
    order_t = v.kinematic.t_s
    gaps = []
    if clock.size > 1:
        d = np.diff(clock)
        limit = max(GAP_MIN_S, 5.0 * float(np.median(d)))
        for k in np.nonzero(d > limit)[0]:
            at = float(f.to_track_time(np.array([order_t[k]]), m)[0])
            gaps.append({"t_s": round(at, 3), "length_s": round(float(d[k]), 3)})
    out["gaps"] = gaps
    span = v.span_s()
    out["vanished_at_s"] = (
        round(float(f.to_track_time(np.array([span[1]]), m)[0]), 3)
        if span is not None and log_end_s - span[1] > VANISHED_S
        else None
    )
    return out


def _rate(t: Array) -> dict[str, float | int | None]:
    if t.size < 2:
        return {
            "count": int(t.size),
            "rate_hz": None,
            "interval_ms_median": None,
            "interval_ms_p99": None,
            "interval_ms_max": None,
            "jitter_ms": None,
        }
    d = np.diff(t) * 1e3
    return {
        "count": int(t.size),
        "rate_hz": float((t.size - 1) / (t[-1] - t[0])) if t[-1] > t[0] else None,
        "interval_ms_median": float(np.median(d)),
        "interval_ms_p99": float(np.percentile(d, 99)),
        "interval_ms_max": float(d.max()),
        "jitter_ms": float(np.std(d)),
    }


def time_in_modes(f: RebuiltFlight, m: Member, log_end_s: float) -> dict[str, float]:
    """Seconds (on the flight's clock) in each flight mode, and armed; the last mode lasts
    to the vehicle's last message."""
    v = m.log
    span = v.span_s()
    end = float(f.to_track_time(np.array([span[1] if span is not None else log_end_s]), m)[0])
    starts = f.to_track_time(np.array([t for t, _m in v.modes], dtype=np.float64), m)
    out: dict[str, float] = {}
    for k, (_t, mode) in enumerate(v.modes):
        t_next = starts[k + 1] if k + 1 < len(v.modes) else end
        out[mode] = out.get(mode, 0.0) + max(0.0, float(t_next - starts[k]))
    armed = 0.0
    arm_t = f.to_track_time(np.array([t for t, _a in v.armed], dtype=np.float64), m)
    for k, (_t, on) in enumerate(v.armed):
        t_next = arm_t[k + 1] if k + 1 < len(v.armed) else end
        armed += max(0.0, float(t_next - arm_t[k])) if on else 0.0
    out = {k: round(x, 3) for k, x in out.items()}
    if v.armed:
        out["(armed)"] = round(armed, 3)
    return out


def link_rows(doc: dict[str, Any]) -> list[list[str]]:
    """A table of the link figures, header first."""
    rows = [
        [
            "vehicle",
            "sysid",
            "setpoints",
            "rate [Hz]",
            "jitter [ms]",
            "max interval [ms]",
            "telemetry [Hz]",
            "gaps",
        ]
    ]
    for name, st in doc.get("link", {}).items():
        sp, tel = st["setpoints"], st["telemetry"]
        gaps = st["gaps"]
        rows.append(
            [
                name,
                str(st["sysid"]),
                str(sp["count"]),
                _fmt(sp["rate_hz"], ".1f"),
                _fmt(sp["jitter_ms"], ".2f"),
                _fmt(sp.get("interval_ms_max"), ".0f"),
                _fmt(tel["rate_hz"], ".1f"),
                ", ".join(f"{g['length_s']:g} s at {g['t_s']:g}" for g in gaps[:3])
                + (f" (+{len(gaps) - 3})" if len(gaps) > 3 else "")
                + (" vanished" if st["vanished_at_s"] is not None else "")
                or "-",
            ]
        )
    return rows


def mode_rows(doc: dict[str, Any]) -> list[list[str]]:
    modes_s = doc.get("modes_s", {})
    names = sorted({mode for v in modes_s.values() for mode in v})
    rows = [["vehicle", *names]]
    for vehicle, times in modes_s.items():
        rows.append([vehicle, *(_fmt(times.get(n), ".1f") for n in names)])
    return rows


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


SEVERITY = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")


def text_rows(doc: dict[str, Any], max_severity: int = 7) -> list[list[str]]:
    """The vehicles' STATUSTEXTs (and the like) in time order, header first."""
    rows = [
        (x["t_s"], name, x["severity"], x["text"])
        for name, texts in doc.get("texts", {}).items()
        for x in texts
        if x["severity"] <= max_severity
    ]
    rows.sort(key=lambda r: r[0])
    head = [["t [s]", "vehicle", "severity", "text"]]
    return head + [
        [f"{t:.2f}", name, SEVERITY[sev] if 0 <= sev < 8 else str(sev), text] for t, name, sev, text in rows
    ]
