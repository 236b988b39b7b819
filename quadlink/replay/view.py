"""A rebuilt flight as the fleet view's messages (``quadlink.view.messages``): the hello, the
reference path, one frame every ``FRAME_DT_S`` of the flight's time (fewer for long logs), and
the flight's events and STATUSTEXTs at their times.

A frame holds each vehicle's newest sample at or before its time, never an interpolation; the
link age is how old that sample is, the rates count the samples of the second before."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from quadlink.config.scenario import Scenario
from quadlink.report.replay_result import Replay, VehicleTrack

from ..view import messages
from .rebuilt import RebuiltFlight

FRAME_DT_S = 0.1
MAX_FRAMES = 6000
GAP_S = 1.0  # a vehicle not heard of for longer is drawn as gone
RATE_WINDOW_S = 1.0
STALE_S = 0.5


def view_messages(
    view: Replay, f: RebuiltFlight, s: Scenario | None, doc: dict[str, Any]
) -> list[dict[str, Any]]:
    grid = _grid(view.vehicles)
    out: list[dict[str, Any]] = [_hello(view, s, grid)]
    ref = _reference(f, s, grid)
    if ref is not None:
        step = max(1, grid.size // 400)
        out.append(
            {
                "type": "plan",
                "ref": [messages.path_point(t, p) for t, p in zip(grid[::step], ref[::step], strict=True)],
            }
        )
    cols = [_columns(v, grid) for v in view.vehicles]
    frames = []
    for i, t in enumerate(grid):
        rows = [c[i] for c in cols]
        frames.append(messages.frame(float(t), "replay", rows, ref[i] if ref is not None else None))
    out.append({"type": "history", "frames": frames})
    out.extend(_events(doc))
    return out


def _grid(vehicles: list[VehicleTrack]) -> np.ndarray:
    spans = [(float(v.t[0]), float(v.t[-1])) for v in vehicles if v.t.size]
    if not spans:
        return np.zeros(0)
    t0, t1 = min(a for a, _ in spans), max(b for _, b in spans)
    dt = max(FRAME_DT_S, (t1 - t0) / MAX_FRAMES)
    return np.arange(t0, t1 + dt / 2, dt)


def _hello(view: Replay, s: Scenario | None, grid: np.ndarray) -> dict[str, Any]:
    lim = s.limits if s is not None else None
    fence = None
    if lim is not None and lim.geofence_min_enu_m is not None and lim.geofence_max_enu_m is not None:
        fence = [messages.vec(lim.geofence_min_enu_m), messages.vec(lim.geofence_max_enu_m)]

    def tol(role: str) -> float | None:
        if lim is None:
            return None
        return lim.leader_tolerance_m if role == "leader" else lim.formation_tolerance_m

    return {
        "type": "hello",
        "mode": "replay",
        "name": view.title,
        "duration": float(grid[-1]) if grid.size else 0.0,
        "vehicles": [{"name": v.name, "role": v.role, "tol": tol(v.role)} for v in view.vehicles],
        "fence": fence,
        "sep": lim.min_separation_m if lim is not None else 1.0,
        "battery_min": s.flight.battery_min_pct if s is not None else 0.0,
    }


def _reference(f: RebuiltFlight, s: Scenario | None, grid: np.ndarray) -> np.ndarray | None:
    if s is None or not f.mission_clock or grid.size == 0:
        return None
    shift = np.array([0.0, 0.0, s.flight.takeoff_altitude_m]) if s.flight.start == "takeoff" else np.zeros(3)
    return np.asarray(f.reference(s)(grid).pos + shift)


def _prior(t: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Index of the newest sample at or before each grid time; -1 where none is recent."""
    i = np.searchsorted(t, grid, side="right") - 1
    ok = i >= 0
    ok[ok] = grid[ok] - t[i[ok]] <= GAP_S
    return np.where(ok, i, -1)


def _rate(t: np.ndarray, grid: np.ndarray) -> np.ndarray:
    return (
        np.searchsorted(t, grid, side="right") - np.searchsorted(t, grid - RATE_WINDOW_S, side="right")
    ) / RATE_WINDOW_S


def _columns(v: VehicleTrack, grid: np.ndarray) -> list[dict[str, Any]]:
    ip, ia, ie = _prior(v.t, grid), _prior(v.att_t, grid), _prior(v.err_t, grid)
    rx, sp = _rate(v.t, grid), _rate(v.sp_t, grid)
    mode_t = np.array([t for t, _ in v.modes], dtype=np.float64)
    im = np.searchsorted(mode_t, grid, side="right") - 1
    rows = []
    for k, g in enumerate(grid):
        pos = v.pos_enu[ip[k]] if ip[k] >= 0 else None
        err = v.err[ie[k]] if ie[k] >= 0 else None
        eul = v.euler[ia[k]] if ia[k] >= 0 else None
        age = float(g - v.t[ip[k]]) if ip[k] >= 0 else None
        rows.append(
            messages.vehicle_entry(
                v.name,
                pos_enu=pos,
                yaw_rad=float(eul[2]) if eul is not None else None,
                desired_enu=pos + err if pos is not None and err is not None else None,
                error_m=float(np.linalg.norm(err)) if err is not None else None,
                tilt_rad=math.acos(max(-1.0, min(1.0, math.cos(eul[0]) * math.cos(eul[1]))))
                if eul is not None
                else None,
                mode=v.modes[im[k]][1] if im[k] >= 0 else "",
                state="flying" if pos is not None else "no data",
                link_age_s=age,
                rx_hz=float(rx[k]),
                sp_hz=float(sp[k]),
                alert=f"no telemetry for {age:.1f} s" if age is not None and age > STALE_S else None,
            )
        )
    return rows


def _events(doc: dict[str, Any]) -> list[dict[str, Any]]:
    out = [
        (float(e["t_s"]), messages.event(e["t_s"], str(e["vehicle"]) or None, "failsafe", str(e["what"])))
        for e in doc.get("events", [])
    ]
    for name, texts in doc.get("texts", {}).items():
        for x in texts:
            kind = "warning" if x["severity"] <= 4 else "text"
            out.append((float(x["t_s"]), messages.event(x["t_s"], name, kind, x["text"])))
    out.sort(key=lambda e: e[0])
    return [e for _, e in out]
