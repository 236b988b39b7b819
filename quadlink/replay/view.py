"""A rebuilt flight as the fleet view's messages (``quadlink.view.messages``): the hello, the
reference path, one frame every ``FRAME_DT_S`` of the flight's time (fewer for long logs), and
the flight's events and STATUSTEXTs at their times.

A frame holds each vehicle's newest sample at or before its time, never an interpolation; the
link age is how old that sample is, the rates count the samples of the second before."""

from __future__ import annotations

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
) -> list[dict[str, Any] | bytes]:
    """The hello, the path, every frame (encoded: ``messages.frame_text``) and the events."""
    grid = _grid(view.vehicles)
    out: list[dict[str, Any] | bytes] = [_hello(view, s, grid)]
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
    num = np.stack([c[0] for c in cols], axis=1) if cols else np.zeros((grid.size, 0, 13))
    for k, t in enumerate(grid):
        texts = [(c[1][k], c[2][k], c[3][k]) for c in cols]
        out.append(
            messages.frame_text(
                float(t),
                ("mission" if t >= 0 else "before the mission") if f.mission_clock else "log",
                ref[k] if ref is not None else None,
                num[k],
                [m for m, _, _ in texts],
                [None] * len(cols),  # a log says armed only in heartbeats: not drawn per frame
                [st for _, st, _ in texts],
                [a for _, _, a in texts],
            )
        )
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


def _newest(t: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Index of the newest sample at or before each grid time; -1 before the first."""
    return np.searchsorted(t, grid, side="right") - 1


def _prior(t: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """``_newest``, and -1 where that sample is older than GAP_S."""
    i = _newest(t, grid)
    ok = i >= 0
    ok[ok] = grid[ok] - t[i[ok]] <= GAP_S
    return np.where(ok, i, -1)


def _rate(t: np.ndarray, grid: np.ndarray) -> np.ndarray:
    return (
        np.searchsorted(t, grid, side="right") - np.searchsorted(t, grid - RATE_WINDOW_S, side="right")
    ) / RATE_WINDOW_S


def _columns(v: VehicleTrack, grid: np.ndarray) -> tuple[np.ndarray, list[str], list[str], list[str | None]]:
    """v at every grid time: its numbers (grid, NUM_COLUMNS), and its mode, state and alert."""
    num = np.full((grid.size, len(messages.NUM_COLUMNS)), np.nan)
    ip, ia, ie = _prior(v.t, grid), _prior(v.att_t, grid), _prior(v.err_t, grid)
    last = _newest(v.t, grid)  # the age counts from it, however old: a silent vehicle stays red
    has_p, has_a, has_e = ip >= 0, ia >= 0, (ie >= 0) & (ip >= 0)
    num[has_p, 0:3] = v.pos_enu[ip[has_p]]
    eul = v.euler[ia[has_a]]
    num[has_a, 3] = eul[:, 2]
    num[has_a, 8] = np.arccos(np.clip(np.cos(eul[:, 0]) * np.cos(eul[:, 1]), -1.0, 1.0))
    err = v.err[ie[has_e]]
    num[has_e, 4:7] = v.pos_enu[ip[has_e]] + err
    num[has_e, 7] = np.linalg.norm(err, axis=1)
    heard = last >= 0
    age = np.full(grid.size, np.nan)
    age[heard] = grid[heard] - v.t[last[heard]]
    num[:, 9] = age
    num[:, 10], num[:, 11] = _rate(v.t, grid), _rate(v.sp_t, grid)
    mode_t = np.array([t for t, _ in v.modes], dtype=np.float64)
    im = np.searchsorted(mode_t, grid, side="right") - 1
    modes = [v.modes[i][1] if i >= 0 else "" for i in im]
    states = [
        "flying" if p else ("silent" if h else "no data yet") for p, h in zip(has_p, heard, strict=True)
    ]
    alerts = [f"no telemetry for {a:.1f} s" if a > STALE_S else None for a in age]  # NaN > x: False
    return num, modes, states, alerts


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
