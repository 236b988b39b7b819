"""An honest verdict: a formation out of its tolerance, or a vehicle that lives at its tilt
limit, is a flight that did not work, whatever else went right.

* Live: an error (against where the vehicle should be, its join included) above its
  tolerance (``limits.leader_tolerance_m`` / ``limits.formation_tolerance_m``) for longer
  than ``limits.tolerance_time_s`` of mission time is an event, once per excursion.
* After the flight: per vehicle the start transient (the largest error until the joins are
  over and JOIN_SETTLE_S after), the largest tilt during and after that, and the share of the
  steady phase (after it) spent at the tilt limit; above ``limits.tilt_limit_share`` the
  vehicle is reported as oscillating (a limit cycle hides in a steady mean).

Pure decisions on numbers; the flight loop feeds them and turns what they say into events.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from quadlink.config.scenario import Scenario

from ..control.inverter import TILT_LIMITED

Array = NDArray[np.float64]

JOIN_SETTLE_S = 5.0  # after the last join ends, the start transient still counts this long
DISTURBED_S = 3.0  # after a disturbance event, time at the tilt limit is its answer


@dataclass
class ToleranceWatch:
    """One vehicle's error against its tolerance, on mission time."""

    tolerance_m: float
    time_s: float
    above_since: float | None = None
    reported: bool = False
    worst_m: float = 0.0

    def update(self, t: float, error_m: float) -> str | None:
        """The event to report, once an excursion has lasted time_s; None otherwise."""
        if not math.isfinite(error_m) or error_m <= self.tolerance_m:
            self.above_since, self.reported, self.worst_m = None, False, 0.0
            return None
        if self.above_since is None:
            self.above_since = t
        self.worst_m = max(self.worst_m, error_m)
        if not self.reported and t - self.above_since >= self.time_s:
            self.reported = True
            return (
                f"out of tolerance: error {self.worst_m:.2f} m above {self.tolerance_m:g} m "
                f"for {t - self.above_since:.1f} s"
            )
        return None


def watch_for(s: Scenario, role: str) -> ToleranceWatch:
    lim = s.limits
    tol = lim.leader_tolerance_m if role == "leader" else lim.formation_tolerance_m
    return ToleranceWatch(tol, lim.tolerance_time_s)


@dataclass(frozen=True)
class Phases:
    """Of one vehicle's flight: the start transient and the steady phase after it."""

    start_transient_m: float | None
    max_tilt_join_deg: float | None
    max_tilt_after_deg: float | None
    tilt_limit_share: float | None  # of the steady phase at the tilt limit; None: no clamp flags

    def as_dict(self) -> dict[str, Any]:
        return {
            "start_transient_m": self.start_transient_m,
            "max_tilt_join_deg": self.max_tilt_join_deg,
            "max_tilt_after_join_deg": self.max_tilt_after_deg,
            "tilt_limit_share": self.tilt_limit_share,
        }


def phases(
    t_err: Array,
    err: Array,
    t: Array,
    tilt: Array,
    flags: Array | None,
    join_end_s: float,
    disturbed: Sequence[tuple[float, float]] = (),
) -> Phases:
    """t_err (k,), err (k, 3): the errors; t, tilt [rad], flags (m,): the ticks. The steady
    phase is after join_end_s, less the disturbed windows (a gust answered at the tilt limit
    is the law doing its job, not a limit cycle)."""
    norm = np.linalg.norm(err, axis=1) if err.size else np.zeros(0)
    early = norm[t_err <= join_end_s]
    during, after = t <= join_end_s, t > join_end_s
    for a, b in disturbed:
        after &= (t < a) | (t > b)

    def top(x: Array) -> float | None:
        return float(np.degrees(np.nanmax(x))) if x.size else None

    share = None
    if flags is not None and np.any(after):
        share = float(np.mean((flags[after].astype(np.int64) & TILT_LIMITED) != 0))
    return Phases(float(early.max()) if early.size else None, top(tilt[during]), top(tilt[after]), share)


def oscillating(p: Phases, share_max: float) -> str | None:
    if p.tilt_limit_share is None or p.tilt_limit_share <= share_max:
        return None
    return (
        f"oscillating: at its tilt limit {100 * p.tilt_limit_share:.0f} % of the steady phase "
        f"(limit {100 * share_max:g} %)"
    )


def oscillating_from(vehicle_doc: dict[str, Any], share_max: float) -> str | None:
    """``oscillating`` on a metrics document's vehicle (its ``mission`` section)."""
    m = vehicle_doc.get("mission")
    if not m:
        return None
    return oscillating(Phases(None, None, None, m.get("tilt_limit_share")), share_max)


def failure_line(events: list[tuple[str, str]]) -> str | None:
    """One line naming the vehicles out of tolerance or oscillating (None: none are)."""
    out = sorted({v for v, what in events if what.startswith("out of tolerance")})
    osc = sorted({v for v, what in events if what.startswith("oscillating")})
    parts = []
    if out:
        parts.append(f"out of tolerance: {', '.join(out)}")
    if osc:
        parts.append(f"oscillating at the tilt limit: {', '.join(osc)}")
    return "; ".join(parts) or None
