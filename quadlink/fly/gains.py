"""Each vehicle's outer-loop gains, for its own attitude response (``control.gain_rule``).

``gains: auto`` slows the paper's loops down per vehicle until their linearised margins on
its response (the config's model, or the autopilot's defaults) meet the rule; configured gains
are flown as they are, with a warning when that response leaves them without margin (the
paper's gains on a real autopilot limit-cycle at the tilt limit: DESIGN.md s6).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from quadlink.config.scenario import Scenario, VehicleConfig

from ..control.constants import GRAVITY
from ..control.gain_rule import PHASE_MARGIN_DEG, Derivation, VehicleResponse, assess, derive
from ..control.gains import GainSet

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
