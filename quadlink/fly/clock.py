"""The fleet's clock: every vehicle's stamps on the leader's clock, and the mission's time.

Each vehicle stamps its telemetry with its own clock (``time_boot_ms``: its boot, its crystal).
Its offset against the leader's is estimated from stamps that arrived together (the median of
the newest OFFSET_SAMPLES: no one sample moves it); a stamp minus its vehicle's offset is the
fleet's time, and the fleet's time minus the mission's start (t0, on the leader's clock) is
mission time. Pure: numbers in, numbers out, no IO and no wall clock of its own (the times of
arrival it compares are handed to it).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable
from typing import Any

OFFSET_SAMPLES = 64
# In the mission a vehicle's clock offset follows its crystal's drift (50 ppm: 3 ms over a
# minute; more on a cheap board) from samples of its stamp against the leader's of the same
# moment: both arrived within OFFSET_TOGETHER_S of each other, and within OFFSET_NEAR_PERIODS of
# a control period of the offset held (a drift moves it by microseconds a sample, and the
# median trails a 5000 ppm drift by 3 ms; a sample a period off, the leader's report of this
# moment lost, or a stamp that jumped, is not the same moment). The median of the newest
# OFFSET_SAMPLES: no one sample moves it.
OFFSET_TOGETHER_S = 0.005
OFFSET_NEAR_PERIODS = 0.4


def mission_time_s(stamp_ms: Any, clock_offset_ms: float, t0_ms: float) -> Any:
    """Mission time [s] of a vehicle's stamp (or array of stamps) [ms on its clock]: the
    milliseconds since the mission's start first, then seconds. Whole milliseconds subtract
    exactly, so a stamp's mission time depends on how long after the start it is, never on
    when the start was (seconds of two large times subtracted round by their size: a lockstep
    flight's first tick came out at -7e-15 s after a longer pre-flight, and its join kicked)."""
    return (stamp_ms - clock_offset_ms - t0_ms) / 1000.0


def fleet_time_s(stamp_ms: float, offset_ms: float) -> float:
    """A vehicle's stamp on the leader's clock [s]; offset_ms: its clock minus the leader's."""
    return (stamp_ms - offset_ms) * 1e-3


class FleetClock:
    """The mission's time base: t0_ms (the mission's start on the leader's clock, None before
    it) and the control period."""

    def __init__(self, period_ms: float) -> None:
        self.period_ms = period_ms
        self.t0_ms: float | None = None  # mission start on the fleet clock

    def mission_time(self, stamp_ms: float, offset_ms: float) -> float:
        """A stamp of a vehicle whose offset is offset_ms, in mission time [s] (-inf before
        the mission has started)."""
        if self.t0_ms is None:
            return -math.inf
        return float(mission_time_s(stamp_ms, offset_ms, self.t0_ms))

    def now(self, ticks: Iterable[float]) -> float | None:
        """The mission's time now: the newest of the mission times its vehicles not lost
        have reported (ticks); None before the mission or with none."""
        if self.t0_ms is None:
            return None
        alive = list(ticks)
        if not alive:
            return None
        return max(alive)

    def same_moment(
        self, stamp_ms: float, wall_s: float, leader_stamp_ms: float, leader_wall_s: float, offset_ms: float
    ) -> bool:
        """Whether a vehicle's newest stamp and the leader's (arrived at wall_s and
        leader_wall_s, the loop's clock) are a sample of their clocks' offset: arrived together,
        and near the offset held (offset_ms). The flight's side decides which vehicles may give
        one at all (both flying, neither rebooted: a lost or rebooted leader drags nothing)."""
        if abs(wall_s - leader_wall_s) > OFFSET_TOGETHER_S:
            return False
        return abs(stamp_ms - leader_stamp_ms - offset_ms) <= OFFSET_NEAR_PERIODS * self.period_ms


def add_offset_sample(samples: list[float], sample_ms: float) -> float:
    """One more sample of a clock's offset against the leader's (its stamp minus the leader's
    of the same moment) into samples, the newest OFFSET_SAMPLES kept; returns their median:
    robust to jitter and to one bad sample."""
    samples.append(sample_ms)
    del samples[:-OFFSET_SAMPLES]
    return float(statistics.median(samples))  # as np.median, at a tenth of its cost on a short list


def rebased_offset_ms(stamp_ms: float, others_fleet_s: list[float]) -> float | None:
    """A rebooted vehicle's clock starts again near 0: the offset that makes its newest stamp
    the fleet's newest time (the newest of the others' reports, on the fleet clock), so that
    its mission time goes on rather than thousands of seconds back (which the loss watch would
    read as silence); None: no other vehicle to take the time from."""
    if not others_fleet_s:
        return None
    return stamp_ms - max(others_fleet_s) * 1000.0


def scenario_offset_s(scenario_t0_fleet_s: float | None, t0_ms: float | None) -> float:
    """An embedded fleet starts its disturbances when every vehicle is offboard (its
    scenario clock's start, on the fleet clock); the mission clock starts at the first
    telemetry after the last accepted mode switch. They agree unless a lost COMMAND_ACK made
    us retry: then the events move by the gap [s]."""
    if scenario_t0_fleet_s is None or t0_ms is None:
        return 0.0
    return round((scenario_t0_fleet_s * 1000.0 - t0_ms) / 1000.0, 3)
