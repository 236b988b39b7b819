"""Outer-loop gains for a vehicle's own attitude response: the paper's loops, slowed down.

The paper designs its position RISE and formation ISMC for an attitude loop far faster than
they are (its RISE at >= 1 kHz). A real autopilot's attitude loop answers a setpoint about
like a first-order lag behind a dead time (DESIGN.md s6: tau ~ 0.14 s behind 60-100 ms), and
the paper's outer gains then limit-cycle at the tilt limit. The rule here:

* **Model.** Each axis of the outer loop sees ``e^{-L s} / (tau s + 1)`` between the
  acceleration it commands and the one it gets (``ResponseModel``: the attitude response for
  x and y, the thrust response for z), behind the loop's own delay (telemetry up + setpoint
  down, and half a control period of zero-order hold), then a double integrator.
* **Linearised laws.** With tanh(s) ~ s near the sliding surface, each law is a PID on the
  error: ISMC (Eq. 56, 59, 60) ``u = Kd e' + Kp e + Ki int(e)`` with Kd = mu + k + c + eps,
  Kp = mu (k + c + eps) + a, Ki = mu a (a the adaptive rate of ``IsmcGains``, 1 in the
  paper); RISE (Eq. 26) the same with Kd = (Ks + 1) / m, Kp = ((Ks + 1)(lambda + sigma) +
  beta) / m, Ki = lambda ((Ks + 1) sigma + beta) / m, m the mass the hover calibration implies.
* **Time scaling.** The paper's loops keep their shape, slowed by a factor kappa per axis:
  every gain of dimension 1/s^n is divided by kappa^n (ISMC: mu, k, c, eps by kappa, the
  adaptive rate by kappa^2; RISE: Ks + 1, lambda, sigma by kappa, beta by kappa^2). With an
  ideal inner loop the closed loop is the paper's, kappa times slower.
* **The integral kept.** The ISMC's adaptive term cancels a steady load (a hover throttle a
  percent off, the centripetal pull of a turning formation) with the paper's integral time,
  Kp / Ki ~ 15 s, whatever kappa: slowed by kappa^2 with the rest it would take an hour at
  kappa 16, and the follower would sit a steady load / Kp off its slot all mission. Its zero
  stays far below any crossover (0.067 rad/s), so it costs about a degree of phase.
* **The rule.** kappa is the smallest >= 1 whose loop, on the vehicle's model, has a phase
  margin of at least ``PHASE_MARGIN_DEG`` and a gain margin of at least ``GAIN_MARGIN`` at
  the nominal thrust calibration, and still ``ROBUST_PHASE_MARGIN_DEG`` with the loop gain
  off by the factors in ``GAIN_ERRORS`` (a hover throttle off by that much, or ArduPilot's
  thrust curve, whose slope near hover is 0.67 of g / hover). The loop separation this gives
  (inner bandwidth over outer crossover) is reported with it.

The paper's sufficient conditions (lambda, sigma > 1/2, Ks > 0) are written for its own time
unit and do not survive a change of time scale; a slowed design may leave them. What this
module guarantees is the linearised margins; the flights in the README are the evidence.

Pure math (numpy), no I/O and no clock.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from .constants import GRAVITY
from .gains import GainSet
from .ismc import IsmcGains
from .rise import RiseGains

Array = NDArray[np.float64]

PHASE_MARGIN_DEG = 45.0
GAIN_MARGIN = 2.0
ROBUST_PHASE_MARGIN_DEG = 30.0
GAIN_ERRORS = (0.6, 1.5)
KAPPA_MAX = 100.0
_KAPPA_STEP = 1.02
_W = np.logspace(-3.0, 3.0, 6000)  # rad/s: where the loop's frequency response is looked at


@dataclass(frozen=True)
class ResponseModel:
    """How a vehicle answers a setpoint: first order with time constant ``time_constant_s``
    behind ``dead_time_s`` (FOPDT), both [s]. From ``quadlink characterize`` or a config."""

    dead_time_s: float
    time_constant_s: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dead_time_s) and 0.0 <= self.dead_time_s <= 1.0):
            raise ValueError(f"dead_time_s: expected 0-1 s, got {self.dead_time_s}")
        if not (np.isfinite(self.time_constant_s) and 0.0 <= self.time_constant_s <= 2.0):
            raise ValueError(f"time_constant_s: expected 0-2 s, got {self.time_constant_s}")


@dataclass(frozen=True)
class VehicleResponse:
    """The attitude response (roll and pitch setpoints: the x, y loops) and the thrust
    response (the z loop) of one vehicle."""

    attitude: ResponseModel
    thrust: ResponseModel

    def axis(self, j: int) -> ResponseModel:
        return self.thrust if j == 2 else self.attitude


# DESIGN.md s6, the step test on real SITL (dead time to 5 %, 10-90 % rise): L = t5 - 0.051 tau,
# tau = rise / ln 9. Thrust: the motors' lag (PX4 SIH_T_TAU 0.05 s) behind the estimator's.
DEFAULT_RESPONSES: dict[str, VehicleResponse] = {
    "ardupilot": VehicleResponse(ResponseModel(0.063, 0.143), ResponseModel(0.03, 0.05)),
    "px4": VehicleResponse(ResponseModel(0.081, 0.143), ResponseModel(0.03, 0.05)),
    # sitl_mock's vehicles hosting the paper's attitude RISE at 2 kHz (quadlink's companion)
    "companion": VehicleResponse(ResponseModel(0.024, 0.023), ResponseModel(0.005, 0.005)),
}


@dataclass(frozen=True)
class Margins:
    """Of one axis' linearised loop: gain crossover [rad/s], phase margin [deg], gain
    margins (how much the loop gain may grow, and shrink, before it goes unstable), the delay
    margin [s] (extra delay it takes) and the loop separation (inner bandwidth 1 / (L + tau)
    over the crossover)."""

    crossover_rad_s: float
    phase_margin_deg: float
    gain_margin: float
    gain_margin_low: float
    delay_margin_s: float
    separation: float

    def meets_rule(self) -> bool:
        return self.phase_margin_deg >= PHASE_MARGIN_DEG and self.gain_margin >= GAIN_MARGIN


@dataclass(frozen=True)
class Pid:
    """A law linearised on one axis: acceleration per error [1/s, 1/s^2, 1/s^3]."""

    kd: float
    kp: float
    ki: float


def ismc_pid(g: IsmcGains, j: int) -> Pid:
    ce = float(g.c[j] + g.eps[j])
    mu, k, a = float(g.mu[j]), float(g.k[j]), float(g.adapt[j])
    return Pid(mu + k + ce, mu * (k + ce) + a, mu * a)


def rise_pid(g: RiseGains, j: int, mass_kg: float) -> Pid:
    k1, lam, sig, beta = float(g.ks[j] + 1.0), float(g.lam[j]), float(g.sigma[j]), float(g.beta[j])
    return Pid(k1 / mass_kg, (k1 * (lam + sig) + beta) / mass_kg, lam * (k1 * sig + beta) / mass_kg)


def loop_margins(pid: Pid, model: ResponseModel, loop_delay_s: float, gain: float = 1.0) -> Margins:
    """Margins of gain * PID * e^{-(L + loop_delay) s} / (tau s + 1) / s^2."""
    w = _W
    s = 1j * w
    num = pid.kd * s * s + pid.kp * s + pid.ki
    delay = model.dead_time_s + loop_delay_s
    mag = gain * np.abs(num) / w**3 / np.sqrt(1.0 + (model.time_constant_s * w) ** 2)
    phase = np.angle(num) - 1.5 * np.pi - delay * w - np.arctan(model.time_constant_s * w)
    down = np.nonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))[0]
    if down.size == 0:
        return Margins(np.nan, -180.0, 0.0, np.inf, 0.0, np.nan)
    i = int(down[-1])
    wc = _cross(w, np.log(mag), i, 0.0)
    pc = float(np.interp(np.log(wc), np.log(w[i : i + 2]), phase[i : i + 2]))
    pm = np.degrees(pc) + 180.0
    above = np.nonzero((phase[:-1] > -np.pi) & (phase[1:] <= -np.pi) & (w[1:] > wc))[0]
    gm = 1.0 / _at(w, mag, phase, int(above[0])) if above.size else np.inf
    below = np.nonzero((phase[:-1] <= -np.pi) & (phase[1:] > -np.pi) & (w[1:] < wc))[0]
    gm_low = 1.0 / _at(w, mag, phase, int(below[-1])) if below.size else 0.0
    inner = 1.0 / max(model.dead_time_s + model.time_constant_s, 1e-6)
    return Margins(wc, pm, gm, gm_low, max(0.0, np.radians(pm)) / wc, inner / wc)


def _cross(w: Array, y: Array, i: int, level: float) -> float:
    """Where y (sampled on log w) crosses level between samples i and i + 1."""
    lw = np.log(w[i : i + 2])
    f = (level - y[i]) / (y[i + 1] - y[i]) if y[i + 1] != y[i] else 0.0
    return float(np.exp(lw[0] + f * (lw[1] - lw[0])))


def _at(w: Array, mag: Array, phase: Array, i: int) -> float:
    """|L| where the phase crosses -pi between samples i and i + 1."""
    wp = _cross(w, phase, i, -np.pi)
    return float(np.exp(np.interp(np.log(wp), np.log(w[i : i + 2]), np.log(mag[i : i + 2]))))


def robust(pid: Pid, model: ResponseModel, loop_delay_s: float) -> bool:
    """The rule for one axis: margins at the nominal gain, and at the calibration errors."""
    if not loop_margins(pid, model, loop_delay_s).meets_rule():
        return False
    return all(
        loop_margins(pid, model, loop_delay_s, g).phase_margin_deg >= ROBUST_PHASE_MARGIN_DEG
        for g in GAIN_ERRORS
    )


def slowed_ismc(g: IsmcGains, kappa: Array) -> IsmcGains:
    """The ISMC time-scaled by kappa (3,) per axis (see the module docstring)."""
    return IsmcGains(g.mu / kappa, g.k / kappa, g.c / kappa, g.eps / kappa, g.adapt / kappa**2)


def derived_ismc(g: IsmcGains, kappa: Array) -> IsmcGains:
    """The ISMC slowed by kappa, its integral time (Kp / Ki of the linearised law) kept at
    g's: the adaptive rate raised (never lowered) until the integral's zero is g's again."""
    slow = slowed_ismc(g, kappa)
    adapt = slow.adapt.copy()
    for j in range(3):
        zero = _integral_zero(ismc_pid(g, j))
        mu, ce = float(slow.mu[j]), float(slow.k[j] + slow.c[j] + slow.eps[j])
        if mu > 2.0 * zero:  # else the surface itself is as slow as the integral: leave it
            adapt[j] = max(adapt[j], zero * mu * ce / (mu - zero))
    return replace(slow, adapt=adapt)


def _integral_zero(pid: Pid) -> float:
    """Ki / Kp [rad/s]: where the integral stops acting."""
    return pid.ki / pid.kp if pid.kp > 0.0 else 0.0


def slowed_rise(g: RiseGains, kappa: Array) -> RiseGains:
    """The position RISE time-scaled by kappa (3,): Ks + 1 scales, so Ks may go below 0."""
    return RiseGains(g.lam / kappa, g.sigma / kappa, (g.ks + 1.0) / kappa - 1.0, g.beta / kappa**2)


@dataclass(frozen=True)
class Derivation:
    """Gains derived for one vehicle, with the kappas and the margins they give."""

    gains: GainSet
    kappa_position: Array  # (3,) the leader RISE's slow-down per axis
    kappa_formation: Array  # (3,) the follower ISMC's
    margins_position: tuple[Margins, Margins, Margins]
    margins_formation: tuple[Margins, Margins, Margins]

    def summary(self, role: str) -> str:
        kappa = self.kappa_position if role == "leader" else self.kappa_formation
        margins = self.margins_position if role == "leader" else self.margins_formation
        law = "RISE" if role == "leader" else "ISMC"
        axes = ", ".join(
            f"{a}: /{k:.1f}, {m.crossover_rad_s:.2f} rad/s, PM {m.phase_margin_deg:.0f} deg, "
            f"GM {m.gain_margin:.1f}, delay margin {m.delay_margin_s * 1e3:.0f} ms"
            for a, k, m in zip("xyz", kappa, margins, strict=True)
        )
        return f"{law} slowed per axis ({axes})"


def _kappa(pid_of: object, model: ResponseModel, loop_delay_s: float) -> float:
    kappa = 1.0
    while kappa <= KAPPA_MAX:
        if robust(pid_of(kappa), model, loop_delay_s):  # type: ignore[operator]
            return kappa
        kappa *= _KAPPA_STEP
    raise ValueError(
        f"no slow-down up to {KAPPA_MAX:g}x meets the margins on a response of "
        f"{model.dead_time_s * 1e3:.0f} ms + {model.time_constant_s:.2f} s"
    )


def derive(
    base: GainSet, response: VehicleResponse, loop_delay_s: float, period_s: float, mass_kg: float
) -> Derivation:
    """Gains for a vehicle whose setpoints take response's dynamics, behind loop_delay_s [s]
    of link (telemetry up plus setpoint down) at a control period of period_s [s]; mass_kg is
    the mass its hover calibration implies (hover thrust / g)."""
    delay = loop_delay_s + 0.5 * period_s
    kp = np.ones(3)
    kf = np.ones(3)
    for j in range(3):
        model = response.axis(j)
        kp[j] = _kappa(
            lambda k, j=j: rise_pid(slowed_rise(base.position, np.full(3, k)), j, mass_kg), model, delay
        )
        kf[j] = _kappa(lambda k, j=j: ismc_pid(derived_ismc(base.formation, np.full(3, k)), j), model, delay)
    position = slowed_rise(base.position, kp)
    formation = derived_ismc(base.formation, kf)
    mp = tuple(loop_margins(rise_pid(position, j, mass_kg), response.axis(j), delay) for j in range(3))
    mf = tuple(loop_margins(ismc_pid(formation, j), response.axis(j), delay) for j in range(3))
    return Derivation(
        replace(base, position=position, formation=formation),
        kp,
        kf,
        mp,  # type: ignore[arg-type]
        mf,  # type: ignore[arg-type]
    )


def assess(
    gains: GainSet, response: VehicleResponse, loop_delay_s: float, period_s: float, mass_kg: float, role: str
) -> tuple[Margins, Margins, Margins]:
    """The margins a vehicle's configured gains give on its response (the pre-flight warning)."""
    delay = loop_delay_s + 0.5 * period_s
    if role == "leader":
        pids = [rise_pid(gains.position, j, mass_kg) for j in range(3)]
    else:
        pids = [ismc_pid(gains.formation, j) for j in range(3)]
    m = [loop_margins(p, response.axis(j), delay) for j, p in enumerate(pids)]
    return m[0], m[1], m[2]


def hover_mass_kg(hover_thrust_n: float) -> float:
    return hover_thrust_n / GRAVITY
