"""What the view's page is sent, as JSON text (one object a message, ``type`` first).

- ``hello``: the flight that does not change: its name, ``mode`` (``live`` or ``replay``), its
  length [s], the vehicles (``name``, ``role``, ``tol``: the error tolerance [m] or null), the
  geofence (``fence``: ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` world ENU [m], or null),
  the minimum separation ``sep`` [m].
- ``plan``: the leader's reference path (``ref``: a list of ``[t, x, y, z]``), once known.
- ``frame``: the fleet at one moment: mission time ``t`` [s] (null before the mission),
  ``phase``, the reference point ``ref`` ``[x, y, z]``, and ``v``: one object a vehicle, in the
  hello's order (``vehicle_entry``).
- ``event``: ``t`` [s] or null, ``vehicle`` (or null), ``kind`` (``failsafe``, ``event``,
  ``warning``, ``text``, ``log``) and ``what``.
- ``history``: ``frames``, a list of frames (a reload's catch-up, or a replay's whole flight).
- ``end``: the flight is over (``why``).

Every number is finite or null: nothing non-finite is ever written (``num``)."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from typing import Any

EVENT_KINDS = ("failsafe", "event", "warning", "text", "log")


def num(x: float | None, digits: int = 3) -> float | None:
    """x rounded for the page, or None when it is missing or not finite."""
    if x is None:
        return None
    x = float(x)
    return round(x, digits) if math.isfinite(x) else None


def vec(v: Iterable[float] | None, digits: int = 3) -> list[float | None] | None:
    if v is None:
        return None
    return [num(c, digits) for c in v]


def path_point(t: float, p: Iterable[float]) -> list[float | None]:
    """[t, x, y, z] of a drawn path, to the centimetre."""
    return [num(t, 2), *(num(c, 2) for c in p)]


def vehicle_entry(
    name: str,
    *,
    pos_enu: Iterable[float] | None,
    yaw_rad: float | None,
    desired_enu: Iterable[float] | None = None,
    error_m: float | None = None,
    tilt_rad: float | None = None,
    mode: str = "",
    armed: bool | None = None,
    state: str = "",
    link_age_s: float | None = None,
    rx_hz: float | None = None,
    sp_hz: float | None = None,
    battery_pct: float | None = None,
    alert: str | None = None,
) -> dict[str, Any]:
    """One vehicle in a frame; alert: its failsafe or lost state in words, None when well."""
    return {
        "n": name,
        "p": vec(pos_enu),
        "yaw": num(yaw_rad),
        "d": vec(desired_enu),
        "e": num(error_m, 4),
        "tilt": num(tilt_rad),
        "mode": mode,
        "armed": armed,
        "state": state,
        "age": num(link_age_s),
        "rx": num(rx_hz, 1),
        "sp": num(sp_hz, 1),
        "bat": num(battery_pct, 0),
        "alert": alert,
    }


def frame(
    t: float | None, phase: str, vehicles: list[dict[str, Any]], ref_enu: Iterable[float] | None
) -> dict[str, Any]:
    return {"type": "frame", "t": num(t), "phase": phase, "ref": vec(ref_enu), "v": vehicles}


def event(t: float | None, vehicle: str | None, kind: str, what: str) -> dict[str, Any]:
    assert kind in EVENT_KINDS, kind
    return {"type": "event", "t": num(t), "vehicle": vehicle, "kind": kind, "what": what}


def encode(msg: dict[str, Any]) -> bytes:
    """Strict JSON: a non-finite number here is a bug upstream, refused rather than sent."""
    return json.dumps(msg, allow_nan=False, separators=(",", ":")).encode()


def log_event(text: str, prefix: str = "quadlink fly: ") -> dict[str, Any]:
    """A line of a command's console log as an event: a warning, or the story of the pre-flight."""
    kind = "warning" if "warning" in text or "FAIL" in text or "refused" in text else "log"
    return event(None, None, kind, text.removeprefix(prefix))
