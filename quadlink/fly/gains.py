"""Each vehicle's outer-loop gains, for its own attitude response (``control.gain_rule``).

``gains: auto`` slows the paper's loops down per vehicle until their linearised margins on
its response (the config's model, or the autopilot's defaults) meet the rule; configured gains
are flown as they are, with a warning when that response leaves them without margin (the
paper's gains on a real autopilot limit-cycle at the tilt limit: DESIGN.md s6).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

from quadlink.config.scenario import Scenario, VehicleConfig

from ..control.constants import GRAVITY
from ..control.gain_rule import PHASE_MARGIN_DEG, Derivation, VehicleResponse, assess, derive
from ..control.gains import GainSet
from ..control.leader import Limits
from ..mavlink.codec import ThrustProfile
from .control import OuterLoop

if TYPE_CHECKING:
    from .vehicle import FlightVehicle

DEFAULT_LINK_DELAY_S = 0.02  # assumed when TIMESYNC has not measured the link
DELAY_QUANTUM_S = 0.01  # measured delays are rounded up to this: the gains do not flicker


def loop_delay_s(s: Scenario, measured_s: float | None, lockstep: bool) -> float:
    """The link delay the rule assumes: the config's, else TIMESYNC's rounded up to
    DELAY_QUANTUM_S; unmeasured, DEFAULT_LINK_DELAY_S, or none for a lockstep simulator (a
    setpoint acts at the stamp it answers, unless its fault pipes delay it: TIMESYNC, answered
    in the simulator's time, measures that)."""
    if s.attitude.loop_delay_s is not None:
        return s.attitude.loop_delay_s
    if measured_s is None or not math.isfinite(measured_s):
        return 0.0 if lockstep else DEFAULT_LINK_DELAY_S
    return DELAY_QUANTUM_S * math.ceil(max(measured_s, 0.0) / DELAY_QUANTUM_S - 1e-9)


@dataclass
class GainPlanner:
    """Derivations cached by what they depend on: vehicles alike share one gain set (the
    flight loop steps the followers of one gain set in one kernel call)."""

    s: Scenario
    _cache: dict[tuple[VehicleResponse, float, float], Derivation] = field(default_factory=dict)

    def response(self, cfg: VehicleConfig, autopilot: str) -> VehicleResponse:
        return self.s.attitude.response(autopilot, cfg.attitude_model)

    def gains(
        self,
        cfg: VehicleConfig,
        autopilot: str,
        weight_n: float,
        delay_s: float,
        response: VehicleResponse | None = None,
    ) -> tuple[GainSet, str]:
        """(gains, one line saying what they are and the margins they have); response: the
        vehicle's as identified in flight, else the config's or the autopilot's default."""
        s = self.s
        response = response or self.response(cfg, autopilot)
        period = 1.0 / s.rates.outer_hz
        mass = weight_n / GRAVITY
        model = response.attitude
        on = (
            f"on {model.dead_time_s * 1e3:.0f} ms + {model.time_constant_s:.3f} s, "
            f"link {delay_s * 1e3:.0f} ms"
        )
        if s.gains_auto:
            key = (response, delay_s, mass)
            if key not in self._cache:
                self._cache[key] = derive(s.gains, response, delay_s, period, mass)
            d = self._cache[key]
            return d.gains, f"gains auto {on}: {d.summary(cfg.role)}"
        margins = assess(s.gains, response, delay_s, period, mass, cfg.role)
        worst = min(m.phase_margin_deg for m in margins[:2])
        law = "RISE" if cfg.role == "leader" else "ISMC"
        note = f"gains {s.gains_profile} {on}: {law} phase margin x/y {worst:.0f} deg"
        if worst < PHASE_MARGIN_DEG:
            note += (
                f" (below {PHASE_MARGIN_DEG:g}: expect oscillation at the tilt limit; "
                "gains: auto derives gains for this response)"
            )
        return s.gains, note


def fleet_lag_s(vehicles: list[FlightVehicle]) -> float | None:
    """The worst TIMESYNC loop lag of the fleet: one link delay for the gain rule, so that
    vehicles alike get one gain set (their followers are stepped in one kernel call)."""
    lags = [v.session.lag_s for v in vehicles if v.session.lag_s is not None]
    return max(lags) if lags else None


def outer_loop(s: Scenario, role: str, gains: GainSet, profile: ThrustProfile) -> OuterLoop:
    """A vehicle's outer loop, within the config's tilt and thrust limits."""
    limits = Limits(
        s.limits.max_tilt_rad,
        s.limits.thrust_min_weight * profile.weight_n,
        min(s.limits.thrust_max_weight * profile.weight_n, profile.max_thrust_n),
    )
    return OuterLoop(role, gains, limits, profile.weight_n)


class GainNotes:
    """Each vehicle's gains, said once for the vehicles that share them."""

    def __init__(self, log: Callable[[str], None]) -> None:
        self.log = log
        self._first: dict[str, str] = {}  # note -> the first vehicle that flies it

    def say(self, name: str, note: str) -> None:
        if note not in self._first:
            self._first[note] = name
            self.log(f"  {name}: {note}")
        else:
            self.log(f"  {name}: gains as {self._first[note]}'s")


def compile_kernels(s: Scenario, log: Callable[[str], None]) -> None:
    """Compile (or load from the cache) the laws' kernels before any vehicle is answered:
    a cold compile takes tens of seconds, which a lockstep fleet would first wait out and
    then, timed out, run ahead through at its free-running speed."""
    started = time.monotonic()
    limits = Limits(s.limits.max_tilt_rad, 1.0, 20.0)
    g = s.gains
    slowed = replace(g, formation=replace(g.formation, adapt=g.formation.adapt * 0.5))
    for gains in (g, slowed):  # an adaptive rate other than 1 steps P by arrays: other kernels
        for role in ("leader", "follower"):
            OuterLoop(role, gains, limits, 10.0).warm_up()
    took = time.monotonic() - started
    if took > 2.0:
        log(f"quadlink fly: control kernels compiled in {took:.0f} s (cached for the next run)")
