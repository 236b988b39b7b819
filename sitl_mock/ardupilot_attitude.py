"""ArduPilot Copter's attitude controller (AC_AttitudeControl, AC_AttitudeControl_Multi), batched.

What GUIDED does with SET_ATTITUDE_TARGET (ModeGuided::angle_control_run -> input_quaternion):
- input shaping (ATC_RATE_FF_ENAB = 1): the attitude target is not the setpoint but a
  quaternion that moves towards it at the angular velocity ``input_shaping_angle`` gives: a
  sqrt controller with P = 1 / ATC_INPUT_TC and the ATC_ACCEL_*_MAX limit, its change itself
  limited by that acceleration; the target is integrated each loop (update_attitude_target).
- attitude_controller_run_quat: the error between target and vehicle split as
  thrust_heading_rotation_angles does (tilt first, then the heading, the yaw error limited to
  AC_ATTITUDE_ACCEL_Y_CONTROLLER_MAX_RADSS / ATC_ANG_YAW_P), a sqrt controller per axis with
  ATC_ANG_*_P and half the ATC_ACCEL limit (bounded as the library bounds it), plus the target's
  angular velocity as feed-forward (faded out beyond 30 degrees of thrust error).
- rate_controller_run: one AC_PID per axis on the gyro (low-passed at INS_GYRO_FILTER), the
  target filtered at ATC_RAT_*_FLTT, the error at FLTE, the derivative of the error at FLTD,
  the integral limited to IMAX and held while the output saturates; output limited to +-1.
- set_throttle_out(thrust, apply_angle_boost = true): the throttle divided by the cosine of
  the tilt (ANGLE_BOOST = 1), as get_throttle_boosted does.

Defaults: libraries/AC_AttitudeControl/AC_AttitudeControl.{h,cpp}, AC_AttitudeControl_Multi.{h,cpp}
(ArduPilot master, Copter 4.5-4.7) and INS_GYRO_FILTER (AP_InertialSensor, 20 Hz). ArduPilot
filters the gyro with a second-order low-pass; a first-order one with the same cutoff stands in.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from quadlink.control import kernel

from .px4_attitude import lowpass_alpha
from .quaternion import (
    Quat,
    Vec,
    q_axis_z,
    q_from_rotation_vector,
    q_inv,
    q_mul,
    q_normalized,
    q_rotate,
    q_rotation_vector,
)

Array = NDArray[np.float64]
Vec3 = tuple[float, float, float]

THRUST_ERROR_ANGLE = math.radians(30.0)  # AC_ATTITUDE_THRUST_ERROR_ANGLE_RAD
ACCEL_RP_CONTROLLER = (math.radians(40.0), math.radians(720.0))  # AC_ATTITUDE_ACCEL_RP_CONTROLLER_MIN/MAX
ACCEL_Y_CONTROLLER = (math.radians(10.0), math.radians(120.0))  # AC_ATTITUDE_ACCEL_Y_CONTROLLER_MIN/MAX


class ArduGains(NamedTuple):
    input_tc: float = 0.15  # ATC_INPUT_TC [s]
    # ATC_ACCEL_R_MAX, ATC_ACCEL_P_MAX 110000 and ATC_ACCEL_Y_MAX 27000 cdeg/s^2
    accel_max: Vec3 = (math.radians(1100.0), math.radians(1100.0), math.radians(270.0))
    ang_p: Vec3 = (4.5, 4.5, 4.5)  # ATC_ANG_RLL_P, ATC_ANG_PIT_P, ATC_ANG_YAW_P
    rate_ff: bool = True  # ATC_RATE_FF_ENAB
    rate_p: Vec3 = (0.135, 0.135, 0.18)  # ATC_RAT_RLL_P, ATC_RAT_PIT_P, ATC_RAT_YAW_P
    rate_i: Vec3 = (0.135, 0.135, 0.018)  # ATC_RAT_*_I
    rate_d: Vec3 = (0.0036, 0.0036, 0.0)  # ATC_RAT_*_D
    rate_imax: Vec3 = (0.5, 0.5, 0.5)  # ATC_RAT_*_IMAX
    flt_t: Vec3 = (20.0, 20.0, 20.0)  # ATC_RAT_*_FLTT [Hz]
    flt_e: Vec3 = (0.0, 0.0, 2.5)  # ATC_RAT_*_FLTE [Hz] (0: none)
    flt_d: Vec3 = (20.0, 20.0, 0.0)  # ATC_RAT_*_FLTD [Hz]
    gyro_cutoff_hz: float = 20.0  # INS_GYRO_FILTER
    angle_boost: bool = True  # ATC_ANGLE_BOOST


class ArduState(NamedTuple):
    target: Array  # (n, 4) the attitude target quaternion
    target_rate: Array  # (n, 3) its angular velocity, target frame [rad/s]
    gyro: Array  # (n, 3) filtered body rates
    pid_target: Array  # (n, 3) AC_PID's filtered target
    pid_error: Array  # (n, 3) its filtered error
    pid_deriv: Array  # (n, 3) its filtered derivative
    integral: Array  # (n, 3)
    saturated: Array  # (n, 3) 1.0 where the output hit +-1 last time (the integral holds)


def new_ardu_state(n: int) -> ArduState:
    z = np.zeros
    target = z((n, 4))
    target[:, 0] = 1.0
    return ArduState(target, z((n, 3)), z((n, 3)), z((n, 3)), z((n, 3)), z((n, 3)), z((n, 3)), z((n, 3)))


@kernel
def sqrt_controller(error: float, p: float, second_ord_lim: float, dt: float) -> float:
    """AP_Math sqrt_controller: P near zero, a constant-deceleration curve beyond."""
    if second_ord_lim <= 0.0:
        rate = error * p
    elif p == 0.0:
        rate = math.copysign(math.sqrt(2.0 * second_ord_lim * abs(error)), error)
    else:
        linear_dist = second_ord_lim / (p * p)
        if error > linear_dist:
            rate = math.sqrt(2.0 * second_ord_lim * (error - 0.5 * linear_dist))
        elif error < -linear_dist:
            rate = -math.sqrt(2.0 * second_ord_lim * (-error - 0.5 * linear_dist))
        else:
            rate = error * p
    if dt > 0.0:  # never overshoot the error in one step
        rate = min(max(rate, -abs(error) / dt), abs(error) / dt)
    return rate


@kernel
def input_shaping_angle(error: float, tc: float, accel_max: float, target_rate: float, dt: float) -> float:
    """AC_AttitudeControl::input_shaping_angle with no desired rate and no rate limit."""
    desired = sqrt_controller(error, 1.0 / max(tc, 0.01), accel_max, dt)
    if accel_max > 0.0:  # the acceleration limit smooths the start of the curve
        step = accel_max * dt
        desired = min(max(desired, target_rate - step), target_rate + step)
    return desired


@kernel
def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@kernel
def thrust_heading_errors(target: Quat, body: Quat, yaw_p: float) -> tuple[Vec, float, float, Quat]:
    """thrust_heading_rotation_angles: (error rotation vector in the body frame, the vehicle's
    tilt, the angle between target and current thrust, the target after the yaw-error limit)."""
    up_target = q_axis_z(target)
    up_body = q_axis_z(body)
    tilt = math.acos(min(max(up_body[2], -1.0), 1.0))
    cx = up_body[1] * up_target[2] - up_body[2] * up_target[1]
    cy = up_body[2] * up_target[0] - up_body[0] * up_target[2]
    cz = up_body[0] * up_target[1] - up_body[1] * up_target[0]
    dot = up_body[0] * up_target[0] + up_body[1] * up_target[1] + up_body[2] * up_target[2]
    thrust_error = math.acos(min(max(dot, -1.0), 1.0))
    length = math.sqrt(cx * cx + cy * cy + cz * cz)
    if length == 0.0 or thrust_error == 0.0:
        axis = (0.0, 0.0, 1.0)
    else:
        axis = q_rotate(q_inv(body), (cx / length, cy / length, cz / length))  # into the body frame
    correction = q_from_rotation_vector(
        (axis[0] * thrust_error, axis[1] * thrust_error, axis[2] * thrust_error)
    )
    rot = q_rotation_vector(correction)
    heading = q_mul(q_inv(correction), q_mul(q_inv(body), target))
    ez = q_rotation_vector(heading)[2]
    lim = ACCEL_Y_CONTROLLER[1] / yaw_p if yaw_p > 0.0 else math.inf
    if abs(ez) > lim:
        ez = min(max(_wrap_pi(ez), -lim), lim)
        target = q_mul(q_mul(body, correction), q_from_rotation_vector((0.0, 0.0, ez)))
    return (rot[0], rot[1], ez), tilt, thrust_error, target


@kernel
def angle_boost(throttle: float, roll: float, pitch: float) -> float:
    """get_throttle_boosted: the throttle over the cosine of the tilt, faded out upside down."""
    cos_tilt = math.cos(roll) * math.cos(pitch)
    inverted = min(max(10.0 * cos_tilt, 0.0), 1.0)
    return throttle * inverted / min(max(cos_tilt, 0.1), 1.0)


@kernel
def ardu_control(st: ArduState, i: int, q: Quat, qd: Quat, gyro_raw: Vec, dt: float, g: ArduGains) -> Vec:
    """One 400 Hz pass of input_quaternion, attitude_controller_run_quat and rate_controller_run
    for vehicle i: the normalized roll, pitch and yaw outputs (-1..1)."""
    a_g = lowpass_alpha(dt, g.gyro_cutoff_hz)
    for j in range(3):
        st.gyro[i, j] += a_g * (gyro_raw[j] - st.gyro[i, j])
    # input_quaternion: advance the target, then shape its angular velocity towards qd
    w = (st.target_rate[i, 0], st.target_rate[i, 1], st.target_rate[i, 2])
    target = q_normalized(
        q_mul(
            (st.target[i, 0], st.target[i, 1], st.target[i, 2], st.target[i, 3]),
            q_from_rotation_vector((w[0] * dt, w[1] * dt, w[2] * dt)),
        )
    )
    if g.rate_ff:
        err = q_rotation_vector(q_mul(q_inv(target), qd))
        for j in range(3):
            st.target_rate[i, j] = input_shaping_angle(
                _wrap_pi(err[j]), g.input_tc, g.accel_max[j], st.target_rate[i, j], dt
            )
    else:
        target = qd
        for j in range(3):
            st.target_rate[i, j] = 0.0
    # attitude_controller_run_quat
    err, _tilt, thrust_error, target = thrust_heading_errors(target, q, g.ang_p[2])
    for j in range(4):
        st.target[i, j] = target[j]
    rp_lo, rp_hi = ACCEL_RP_CONTROLLER
    y_lo, y_hi = ACCEL_Y_CONTROLLER
    rate0 = sqrt_controller(err[0], g.ang_p[0], min(max(0.5 * g.accel_max[0], rp_lo), rp_hi), dt)
    rate1 = sqrt_controller(err[1], g.ang_p[1], min(max(0.5 * g.accel_max[1], rp_lo), rp_hi), dt)
    rate2 = sqrt_controller(err[2], g.ang_p[2], min(max(0.5 * g.accel_max[2], y_lo), y_hi), dt)
    ff = q_rotate(q_mul(q_inv(q), target), (st.target_rate[i, 0], st.target_rate[i, 1], st.target_rate[i, 2]))
    if thrust_error > 2.0 * THRUST_ERROR_ANGLE:
        rate2 = st.gyro[i, 2]
    elif thrust_error > THRUST_ERROR_ANGLE:
        k = 1.0 - (thrust_error - THRUST_ERROR_ANGLE) / THRUST_ERROR_ANGLE
        rate0 += ff[0]
        rate1 += ff[1]
        rate2 = st.gyro[i, 2] * (1.0 - k) + (rate2 + ff[2]) * k
    else:
        rate0 += ff[0]
        rate1 += ff[1]
        rate2 += ff[2]
    # rate_controller_run: AC_PID::update_all on each axis
    out0 = 0.0
    out1 = 0.0
    out2 = 0.0
    for j in range(3):
        rate = rate0 if j == 0 else (rate1 if j == 1 else rate2)
        last = st.pid_error[i, j]
        st.pid_target[i, j] += lowpass_alpha(dt, g.flt_t[j]) * (rate - st.pid_target[i, j])
        st.pid_error[i, j] += lowpass_alpha(dt, g.flt_e[j]) * (
            (st.pid_target[i, j] - st.gyro[i, j]) - st.pid_error[i, j]
        )
        d = (st.pid_error[i, j] - last) / dt
        st.pid_deriv[i, j] += lowpass_alpha(dt, g.flt_d[j]) * (d - st.pid_deriv[i, j])
        e = st.pid_error[i, j]
        integ = st.integral[i, j]
        if st.saturated[i, j] == 0.0 or (integ > 0.0 and e < 0.0) or (integ < 0.0 and e > 0.0):
            integ = min(max(integ + e * g.rate_i[j] * dt, -g.rate_imax[j]), g.rate_imax[j])
            st.integral[i, j] = integ
        u = g.rate_p[j] * e + integ + g.rate_d[j] * st.pid_deriv[i, j]
        st.saturated[i, j] = 1.0 if abs(u) >= 1.0 else 0.0
        u = min(max(u, -1.0), 1.0)
        if j == 0:
            out0 = u
        elif j == 1:
            out1 = u
        else:
            out2 = u
    return (out0, out1, out2)


@kernel
def ardu_reset(st: ArduState, i: int, q: Quat, gyro_raw: Vec) -> None:
    """relax_attitude_controllers: the target is the vehicle's attitude, at rest; PIDs reset."""
    for j in range(4):
        st.target[i, j] = q[j]
    for j in range(3):
        st.target_rate[i, j] = 0.0
        st.gyro[i, j] = gyro_raw[j]
        st.pid_target[i, j] = 0.0
        st.pid_error[i, j] = -gyro_raw[j]
        st.pid_deriv[i, j] = 0.0
        st.integral[i, j] = 0.0
        st.saturated[i, j] = 0.0
