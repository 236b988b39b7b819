"""One sample's outcome and figures as a row, and the rows file that holds them.

Outcomes: ``diverged`` (a non-finite state or an error beyond ``metrics.diverge_error_m``),
``limit`` (it flew, but a tilt, thrust or rotor limit was still active in its last 2 s: the
limit cycle of DESIGN.md s8), ``outside`` (it flew, and a steady error or a disturbance
peak exceeded the tolerance) and ``ok``.

The rows file is CSV: pandas (``read_csv``) and polars (``read_csv``) read it as it is, and no
columnar library earns its install (pyarrow is over 100 MB) for files of this size. Each row is
written and flushed as its sample finishes; a row cut short by a kill is dropped on resume.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from quadlink.report.metrics import LIMIT_BITS
from quadlink.sim.runner import SimResult

from .spec import Tolerance

OUTCOMES = ("ok", "outside", "limit", "diverged")
LIMIT_WINDOW_S = 2.0
FIGURES = (
    "leader_steady_m",
    "leader_peak_m",
    "leader_max_m",
    "follower_steady_m",
    "follower_peak_m",
    "follower_max_m",
    "max_tilt_deg",
    "settle_s",
    "limit_tilt_s",
    "limit_thrust_s",
    "limit_rotors_s",
    "diverged_at_s",
)


def _worst(values: Iterable[float | None]) -> float:
    got = [v for v in values if v is not None]
    return max(got) if got else math.nan


def summary_figures(doc: dict[str, Any], result: SimResult) -> dict[str, float]:
    """The sample's figures (``FIGURES``) from its metrics document, worst vehicle of each role."""
    vs = doc["vehicles"]

    def role(name: str) -> list[dict[str, Any]]:
        return [v for v in vs.values() if v["role"] == name]

    out: dict[str, float] = {}
    for r in ("leader", "follower"):
        group = role(r)
        out[f"{r}_steady_m"] = _worst(v.get("steady_mean_norm_m") for v in group)
        out[f"{r}_peak_m"] = _worst(e["peak_norm_m"] for v in group for e in v.get("events", []))
        out[f"{r}_max_m"] = _worst(float(np.linalg.norm(v["max_abs_m"])) for v in group if "max_abs_m" in v)
    tilt = _worst(v.get("max_tilt_rad") for v in vs.values())
    out["max_tilt_deg"] = math.degrees(tilt) if math.isfinite(tilt) else math.nan
    settles = [e["settle_s"] for v in vs.values() for e in v.get("events", [])]
    out["settle_s"] = math.inf if any(s is None for s in settles) else _worst(settles)
    for name in LIMIT_BITS:
        out[f"limit_{name}_s"] = _worst(v.get("limit_active_s", {}).get(name) for v in vs.values())
    out["diverged_at_s"] = result.diverged_at_s if result.diverged_at_s is not None else math.nan
    return out


def at_limit_at_the_end(result: SimResult) -> bool:
    """Whether any limit flag is set in the last LIMIT_WINDOW_S of the flight (at most its
    second half): a limit still hit when every disturbance has passed is a limit cycle (DESIGN.md
    s8), where a disturbance riding on a limit for a moment is not."""
    if result.t.size == 0:
        return False
    window = min(LIMIT_WINDOW_S, 0.5 * (result.t[-1] - result.t[0]))
    end = result.t >= result.t[-1] - window
    return bool(np.any(result.flags[end] != 0.0))


def outcome(result: SimResult, fig: dict[str, float], tol: Tolerance) -> str:
    if result.diverged:
        return "diverged"
    if at_limit_at_the_end(result):
        return "limit"
    steady = max(fig["leader_steady_m"], _nan_low(fig["follower_steady_m"]))
    peak = max(_nan_low(fig["leader_peak_m"]), _nan_low(fig["follower_peak_m"]))
    return "ok" if steady <= tol.steady_m and peak <= tol.peak_m else "outside"


def _nan_low(x: float) -> float:
    return -math.inf if math.isnan(x) else x


def columns(keys: Sequence[str]) -> list[str]:
    return ["sample", *keys, "outcome", *FIGURES, "reason"]


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else ("inf" if v == math.inf else repr(v))
    return str(v)


class RowsFile:
    """rows.csv, appended a row at a time, each flushed to the disk as it is written."""

    def __init__(self, path: Path, header: list[str]) -> None:
        self.path = path
        self.header = header
        fresh = not path.exists() or path.stat().st_size == 0
        self._f = path.open("a", encoding="utf-8", newline="")
        if fresh:
            self._write(header)

    def _write(self, cells: Sequence[str]) -> None:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(cells)
        self._f.write(buf.getvalue())
        self._f.flush()
        os.fsync(self._f.fileno())

    def write(self, row: dict[str, Any]) -> None:
        self._write([_cell(row.get(c, "")) for c in self.header])

    def close(self) -> None:
        self._f.close()


def read_rows(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    """(header, rows) of a rows file; a last line cut short (no newline) is cut off the file."""
    if not path.exists():
        return [], []
    raw = path.read_bytes()
    if raw and not raw.endswith(b"\n"):
        keep = raw.rfind(b"\n") + 1
        with path.open("r+b") as f:  # cut in place: a rewrite killed half way would lose every row
            f.truncate(keep)
        raw = raw[:keep]
    text = raw.decode("utf-8", errors="replace")
    reader = csv.reader(io.StringIO(text))
    lines = list(reader)
    if not lines:
        return [], []
    header = lines[0]
    return header, [
        dict(zip(header, cells, strict=False)) for cells in lines[1:] if len(cells) == len(header)
    ]
