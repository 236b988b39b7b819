"""The companion's control law: the tracking differentiator and the attitude RISE (paper
Eq. 12-14, 42-51) as one vehicle's step, its gain sets and their check against the loop rate.

Frames: the law works on ZYX Euler angles in world ENU / body FLU and gives torque [N m] in
FLU (``quadlink.control.attitude``); ``quadlink.model.frames`` turns it into FRD at the wire.

Physics first (DESIGN.md s6): sampled at dt, the law's rate feedback multiplies the rate
error by 1 - (Ks + 1) dt / J each tick, and the paper's gains need >= 1 kHz. The companion
checks its gains against its rate before it runs (``check_gains``) and ships
``COMPANION_250HZ`` for the 250 Hz a MAVLink telemetry stream gives.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from quadlink.control.attitude import AttitudeRise, sampled_gain_ratio
from quadlink.control.gains import PAPER
from quadlink.control.rise import RiseGains
from quadlink.control.stability import gains_stable, min_stable_rate
from quadlink.errors import QuadlinkError
from quadlink.model import frames
from quadlink.plant.dynamics import Airframe

Array = NDArray[np.float64]

# The paper's attitude gains (PAPER.attitude) scaled for a 250 Hz loop on the default airframe:
# gamma and delta x 0.2, Ks x 0.01, beta x 0.25. How they were chosen: the sampled rate
# feedback (Ks + 1) dt / J must stay below 1 to survive one tick of link delay (a torque that
# misses its tick is held one more), and the "+ 1" in the law (Ks + I) already spends 0.53 of
# it on roll at 250 Hz, so Ks can only be a small fraction of the paper's; gamma and delta,
# which set the slow poles, then came down until the whole discrete loop (``closed_loop_radius``:
# plant without its angular drag, 0 and 1 tick of delay) is stable with room to spare, for a
# 30 % lighter or 50 % heavier vehicle too, its slowest decay about 8 1/s on roll and pitch and
# 3 1/s on yaw; beta came down with them, as it integrates alongside delta. On sitl_mock's plant
# and mixer (tests/test_companion.py, on the plant and over MAVLink) it takes a 10-degree roll
# step to 90 % in 0.18-0.2 s with a 2-degree overshoot (the law feeds the raw step into its
# integral: a zero at about -gamma delta / (gamma + delta), slower than the poles) and leaves
# 0.001 degree after 2 s.
COMPANION_250HZ = RiseGains(
    lam=PAPER.attitude.lam * 0.2,  # gamma: 10, 10, 3  [1/s]
    sigma=PAPER.attitude.sigma * 0.2,  # delta: 10, 10, 4  [1/s]
    ks=PAPER.attitude.ks * 0.01,  # Ks: 0.1, 0.05, 0.1  [N m s/rad]
    beta=PAPER.attitude.beta * 0.25,  # beta: 1, 1.25, 2.5  [N m/s]
)
# The tracking differentiator's r [rad/s^2]: the paper's r_phi = 1. Stepped by forward Euler
# its x2 chatters by r dt, 0.004 rad/s at 250 Hz (sitl_mock's r = 20 would put 0.08 rad/s into
# e2, about 0.13 N m of torque noise on the rotors). The price: x2 needs 2 sqrt(step / r) to
# settle, 0.84 s for a 10-degree setpoint step, and biases the attitude by x2 / gamma meanwhile
# (about 2 degrees at worst). --td-r trades one for the other.
COMPANION_TD_R = PAPER.td_r

GAIN_SETS: dict[str, tuple[RiseGains, float]] = {
    "companion-250hz": (COMPANION_250HZ, COMPANION_TD_R),
    "paper": (PAPER.attitude, PAPER.td_r),
}

# sitl_mock's default airframe: the paper's vehicle, quadlink.plant.dynamics.Airframe's defaults.
# For a real vehicle these come from its airframe: inertia from its model or a swing test, the
# torque scales from what the vehicle's mixer makes of a normalized +-1 command.
_AIRFRAME = Airframe()
_ARM_M = _AIRFRAME.arm
_ROTOR_MAX_N = _AIRFRAME.rotor_thrust_max  # thrust_coeff * rotor_speed_max^2, about 10 N
_YAW_PER_THRUST_M = _AIRFRAME.torque_coeff / _AIRFRAME.thrust_coeff
DEFAULT_INERTIA = _AIRFRAME.inertia  # kg m^2, roll, pitch, yaw
DEFAULT_TORQUE_SCALE_RP = 2.0 * _ARM_M * _ROTOR_MAX_N  # N m at +-1 on roll and pitch (4.0)
DEFAULT_TORQUE_SCALE_YAW = 4.0 * _YAW_PER_THRUST_M * _ROTOR_MAX_N  # N m at +-1 on yaw (8.27)


def _triple(a: Array, fmt: str = "g") -> str:
    return "/".join(format(float(x), fmt) for x in a)


def check_gains(name: str, gains: RiseGains, inertia: Array, rate_hz: float) -> None:
    """Refuse (QuadlinkError, one line) gains that the sampled loop cannot hold at rate_hz,
    naming the gains and the rate, and saying which rate or gain set would work."""
    if gains_stable(gains, inertia, rate_hz):
        return
    ratio = sampled_gain_ratio(gains.ks, inertia, rate_hz)
    need = min_stable_rate(gains, inertia)
    fixes = [f"they need --rate >= {need:g} Hz" if need is not None else "no rate holds them"]
    others = [n for n, (g, _) in GAIN_SETS.items() if n != name and gains_stable(g, inertia, rate_hz)]
    if others:
        fixes.append(f"or use --gains {others[0]} at {rate_hz:g} Hz")
    raise QuadlinkError(
        f"--gains {name} (Ks {_triple(gains.ks)}, gamma {_triple(gains.lam)}, "
        f"delta {_triple(gains.sigma)}, beta {_triple(gains.beta)}) are unstable at --rate {rate_hz:g} Hz "
        f"on --inertia {_triple(inertia)} kg m^2: the sampled rate feedback (Ks+1) dt/J is "
        f"{_triple(ratio, '.2f')} and must stay below 1 (one tick of link delay); " + ", ".join(fixes)
    )


class TorqueLaw:
    """TD + attitude RISE -> normalized FRD torque: no I/O, no clock but the caller's t.

    ``step(t, eta_d, eta, eta_dot)`` takes the vehicle's time [s], the setpoint and attitude
    as ENU/FLU Euler angles [rad] and Euler rates [rad/s]; it returns the normalized torque
    (3,) in FRD (-1..1 each) and the law's torque (3,) [N m] in FLU before the limit. The
    part the limit cuts off is handed back to the law next step as its anti-windup residual.
    """

    def __init__(self, gains: RiseGains, td_r: float, torque_scale: Array) -> None:
        self.rise = AttitudeRise(gains, td_r)
        self.scale = np.asarray(torque_scale, dtype=np.float64)
        self.residual = np.zeros(3)

    def reset(self) -> None:
        """Start the law again from the next step: zero integral, e2(0) and the differentiator
        taken afresh, so its first output is zero torque."""
        self.rise.reset()
        self.residual[:] = 0.0

    def step(self, t_s: float, eta_d: Array, eta: Array, eta_dot: Array) -> tuple[Array, Array]:
        tau_flu = self.rise.update(t_s, eta_d, eta, eta_dot, self.residual)[0]
        controls = np.clip(frames.flu_to_frd(tau_flu) / self.scale, -1.0, 1.0)
        produced_flu = frames.frd_to_flu(controls * self.scale)
        self.residual[:] = tau_flu - produced_flu
        return controls, tau_flu.copy()


__all__ = [
    "COMPANION_250HZ",
    "COMPANION_TD_R",
    "DEFAULT_INERTIA",
    "DEFAULT_TORQUE_SCALE_RP",
    "DEFAULT_TORQUE_SCALE_YAW",
    "GAIN_SETS",
    "TorqueLaw",
    "check_gains",
]
