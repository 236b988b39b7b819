"""What a throttle becomes on each autopilot's SITL vehicle: the thrust curve, the battery behind
it, ArduPilot's spool-up, and the motors' lag.

PX4 with its SIH quadrotor: the allocator hands each motor its share of the thrust setpoint as
it is (no thrust model, THR_MDL_FAC = 0) and SIH makes T_MAX u of thrust a motor, so thrust is
linear in throttle, through MPC_THR_HOVER = 0.5 at hover (SIH's 1 kg on 4 x 5 N hovers at 0.49);
SIH's motors lag the command by a first-order SIH_T_TAU = 0.05 s (sih.cpp read_motors).

ArduPilot Copter SITL, GUID_OPTIONS = 8 (the throttle is the thrust demand d, 0..1):
AP_MotorsMulticopter linearises it with MOT_THST_EXPO (0.65) into the actuator command
c = MOT_SPIN_MIN + (MOT_SPIN_MAX - MOT_SPIN_MIN) r(d) (0.15, 0.95; no voltage compensation with
MOT_BAT_VOLT_MAX = 0), and the SITL motor makes thrust V^2 ((1 - e) c + e c^2) with its own
propExpo e = 0.65 (SIM_Frame's default model) from a 3-cell pack (maxVoltage 12.6 V). The
linearisation does not cancel the spin-range offset, so thrust is not proportional to d: near
hover one unit of throttle gives less acceleration than g / hover. What is not in those sources
is chosen to reproduce what real Copter SITL measures (DESIGN.md s6, s8):
- the pack sags under load, BATTERY_SAG_V_PER_CMD volts per unit of motor command: with it the
  slope near hover comes out at the measured 18.6 m/s^2 per unit (20.6 without);
- it drains BATTERY_DRAIN_V per second of hover-equivalent load, so that the hover throttle
  rises from 0.355 to 0.37 over about three minutes of flight (measured: 0.355-0.37 in a flight);
- the vehicle hovers at 0.355 on a full pack (measured) while MOT_THST_HOVER reports 0.39 (the
  reference-battery calibration of SITL's frame; at 12.09 V this curve hovers at 0.40).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from quadlink.control import kernel

Array = NDArray[np.float64]

CURVE_LINEAR = 1  # PX4 / SIH
CURVE_EXPO = 2  # ArduPilot / SITL

PX4_HOVER = 0.5  # MPC_THR_HOVER
PX4_MOTOR_TAU_S = 0.05  # SIH_T_TAU
ARDU_HOVER = 0.355  # measured on real Copter SITL (MOT_THST_HOVER says 0.39)
ARDU_THST_EXPO = 0.65  # MOT_THST_EXPO
ARDU_SPIN_MIN = 0.15  # MOT_SPIN_MIN
ARDU_SPIN_MAX = 0.95  # MOT_SPIN_MAX
SITL_PROP_EXPO = 0.65  # SIM_Frame default model propExpo
SITL_FULL_V = 12.6  # SIM_Frame default model maxVoltage, 3 cells
BATTERY_SAG_V_PER_CMD = 1.5  # chosen: the 18.6 m/s^2 per unit near hover
BATTERY_DRAIN_V = 0.163 / 180.0  # chosen: the hover 0.355 -> 0.37 after 180 s of hover
# ArduPilot spools from ground idle to spin_min (GROUND_IDLE), then ramps the throttle limit up
# (SPOOLING_UP), each over MOT_SPOOL_TIME, 0.5 s by default; with that alone a vehicle would lift
# off 0.35 s after its first throttle, but real Copter SITL makes almost no lift for its first
# 1-2 s (measured; the SITL's own motor model adds the rest). Each ramp takes this long here,
# chosen so that a vehicle on the ground lifts off about a second after its first throttle.
ARDU_SPOOL_S = 1.5
ARDU_SPIN_ARM = 0.10  # MOT_SPIN_ARM: ground idle, a fraction of the range below spin_min
# The SITL motor has no first-order lag to copy (it slews its command); this time constant is
# chosen with the step test: it puts the dead time (72 ms) and the rise (0.33 s) in the measured
# range on this airframe, whose strong angular drag slows the rate loop that SITL's frame does not.
ARDU_MOTOR_TAU_S = 0.09


class MotorParams(NamedTuple):
    curve: int  # CURVE_LINEAR or CURVE_EXPO
    hover: float  # throttle that hovers on a fresh vehicle
    tau: float  # s, first-order lag of thrust and torque
    expo: float
    spin_min: float
    spin_max: float
    prop_expo: float
    full_v: float
    sag_v: float
    drain_v: float
    spool_s: float
    spin_arm: float
    ratio_grid: Array  # (k,) nominal thrust / weight at the throttles of throttle_grid
    throttle_grid: Array  # (k,) 0..1


def px4_motors() -> MotorParams:
    return _with_grid(
        MotorParams(CURVE_LINEAR, PX4_HOVER, PX4_MOTOR_TAU_S, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0,
                    np.zeros(0), np.zeros(0))
    )  # fmt: skip


def ardupilot_motors() -> MotorParams:
    return _with_grid(
        MotorParams(
            CURVE_EXPO,
            ARDU_HOVER,
            ARDU_MOTOR_TAU_S,
            ARDU_THST_EXPO,
            ARDU_SPIN_MIN,
            ARDU_SPIN_MAX,
            SITL_PROP_EXPO,
            SITL_FULL_V,
            BATTERY_SAG_V_PER_CMD,
            BATTERY_DRAIN_V,
            ARDU_SPOOL_S,
            ARDU_SPIN_ARM,
            np.zeros(0),
            np.zeros(0),
        )
    )


def _with_grid(mp: MotorParams) -> MotorParams:
    d = np.linspace(0.0, 1.0, 201)
    ratio = np.array([thrust_ratio(float(x), 0.0, mp) for x in d])
    return mp._replace(ratio_grid=ratio, throttle_grid=d)


@kernel
def _expo_thrust(d: float, volts: float, mp: MotorParams) -> float:
    """SITL thrust (arbitrary units) at thrust demand d on a pack resting at ``volts``."""
    d = min(max(d, 0.0), 1.0)
    e = mp.expo
    r = ((e - 1.0) + math.sqrt((1.0 - e) * (1.0 - e) + 4.0 * e * d)) / (2.0 * e)  # thrust_to_actuator
    c = mp.spin_min + (mp.spin_max - mp.spin_min) * r
    v = volts - mp.sag_v * c
    ep = mp.prop_expo
    return v * v * ((1.0 - ep) * c + ep * c * c)


@kernel
def thrust_ratio(d: float, drained_v: float, mp: MotorParams) -> float:
    """Thrust over the fresh vehicle's hover thrust at throttle d, ``drained_v`` volts into the pack."""
    if mp.curve == CURVE_LINEAR:
        return min(max(d, 0.0), 1.0) / mp.hover
    return _expo_thrust(d, mp.full_v - drained_v, mp) / _expo_thrust(mp.hover, mp.full_v, mp)


@kernel
def throttle_for(ratio: float, mp: MotorParams) -> float:
    """The throttle the autopilot's own loops command for a thrust (over weight): the inverse of
    the fresh curve, as a hover-throttle estimate makes it."""
    return float(np.interp(ratio, mp.ratio_grid, mp.throttle_grid))


@kernel
def spooled_ratio(
    spin_up: Array, limit: Array, i: int, demand: float, unlimited: bool, drained_v: float, dt: float,
    mp: MotorParams,
) -> float:  # fmt: skip
    """Thrust over hover weight after AP_MotorsMulticopter::output_logic: spin_up (0..1 of
    spin_min) and limit (the throttle ceiling) are vehicle i's spool state; ``unlimited`` is
    whether the vehicle asks for THROTTLE_UNLIMITED (in the air, or a positive throttle)."""
    step = dt / mp.spool_s
    idle = mp.spin_arm / mp.spin_min
    if not unlimited:  # GROUND_IDLE wanted: spin at MOT_SPIN_ARM, the ceiling closes
        spin_up[i] = min(spin_up[i] + step, idle) if spin_up[i] < idle else max(spin_up[i] - step, idle)
        limit[i] = 0.0
        return spin_up[i] * thrust_ratio(0.0, drained_v, mp)
    if spin_up[i] < 1.0:  # GROUND_IDLE -> spin_min first, no throttle yet
        spin_up[i] = min(spin_up[i] + step, 1.0)
        limit[i] = 0.0
        return spin_up[i] * thrust_ratio(0.0, drained_v, mp)
    if limit[i] < 1.0:  # SPOOLING_UP: the ceiling rises until it passes the demand
        limit[i] += step
        if limit[i] >= demand:
            limit[i] = 1.0
    return thrust_ratio(min(demand, limit[i]), drained_v, mp)
