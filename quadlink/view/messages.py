"""What the view's page is sent, as JSON text (one object a message, ``type`` first).

- ``hello``: the flight that does not change: its name, ``mode`` (``live`` or ``replay``), its
  length [s], the vehicles (``name``, ``role``, ``tol``: the error tolerance [m] or null), the
  geofence (``fence``: ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` world ENU [m], or null),
  the minimum separation ``sep`` [m].
- ``plan``: the leader's reference path (``ref``: a list of ``[t, x, y, z]``), once known.
- ``frame``: the fleet at one moment: mission time ``t`` [s] (null before the mission),
  ``phase``, the reference point ``ref`` ``[x, y, z]``, and one row a vehicle in the hello's
  order: ``num`` (the numbers of ``NUM_COLUMNS``, null where unknown), ``mode``, ``armed``,
  ``state`` and ``alert`` (its failsafe or lost state in words, null when well). Columns, so
  that the numbers of a whole fleet are rounded and written in one call (``frame_text``).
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

import numpy as np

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


NUM_COLUMNS = (
    "x",  # world ENU position [m]
    "y",
    "z",
    "yaw",  # [rad], ENU (0: east, counter-clockwise)
    "dx",  # where it should be (its slot; the leader's reference) [m]
    "dy",
    "dz",
    "e",  # |error| [m]
    "tilt",  # [rad]
    "age",  # link age: wall time since its newest position [s]
    "rx",  # positions received a second of its own time
    "sp",  # setpoints sent a second of mission time
    "bat",  # battery [%]
)
_DIGITS = (3, 3, 3, 3, 3, 3, 3, 4, 3, 3, 1, 1, 0)
_SCALE = 10.0 ** np.array(_DIGITS)


def frame_text(
    t: float | None,
    phase: str,
    ref_enu: Iterable[float] | None,
    values: np.ndarray,
    mode: list[str],
    armed: list[bool | None],
    state: list[str],
    alert: list[str | None],
) -> bytes:
    """A frame, encoded. values: (vehicles, len(NUM_COLUMNS)), NaN where unknown: written null."""
    rounded = np.rint(values * _SCALE) / _SCALE  # one pass for the whole fleet
    # json writes a non-finite float as NaN/Infinity; the page gets null (strict JSON)
    cols = json.dumps(rounded.tolist(), separators=(",", ":"))
    cols = cols.replace("-Infinity", "null").replace("Infinity", "null").replace("NaN", "null")
    head = json.dumps(
        {"type": "frame", "t": num(t), "phase": phase, "ref": vec(ref_enu)},
        allow_nan=False,
        separators=(",", ":"),
    )
    tail = json.dumps(
        {"mode": mode, "armed": armed, "state": state, "alert": alert}, allow_nan=False, separators=(",", ":")
    )
    return (head[:-1] + ',"num":' + cols + "," + tail[1:]).encode()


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
