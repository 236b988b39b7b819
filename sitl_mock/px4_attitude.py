"""PX4's multicopter attitude and rate controllers (mc_att_control, mc_rate_control), batched.

The structure follows PX4 main about v1.16 (DESIGN.md s6 measured that version):
- AttitudeControl::update: the reduced attitude (tilt first: the rotation taking the body z
  axis onto the desired one), the remaining yaw scaled by MC_YAW_WEIGHT, the error as twice the
  vector part of q^-1 q_d, times the P gains (the yaw gain divided by the weight, as
  setProportionalGain does), limited to MC_*RATE_MAX. PX4 after 1.16 puts a reference model
  (MC_REF_W_N) in front; the measured version has none, so neither has this one.
- RateControl::update: K (P e + I int e - D d(gyro)/dt) + FF rate_sp, the integral with PX4's
  attenuation for large errors (i_factor) and its limit MC_*R_INT_LIM, not integrated on the
  ground; the yaw torque through MC_YAW_TQ_CUTOFF.
- The gyro the rate loop reads is low-passed at IMU_GYRO_CUTOFF, its derivative (the D term's
  input) at IMU_DGYRO_CUTOFF. PX4 uses second-order Butterworth filters; first-order ones with
  the same cutoffs stand in for them here (a few ms less lag).

Defaults are PX4's published ones: src/modules/mc_att_control/mc_att_control_params.c,
src/modules/mc_rate_control/mc_rate_control_params.yaml, src/modules/sensors/
vehicle_angular_velocity/imu_gyro_parameters.c (PX4-Autopilot main, 2024-2025).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from quadlink.control import kernel

from .quaternion import Quat, Vec, q_axis_z, q_between, q_canonical, q_inv, q_mul

Array = NDArray[np.float64]
Vec3 = tuple[float, float, float]


class Px4Gains(NamedTuple):
    att_p: Vec3 = (6.5, 6.5, 2.8)  # MC_ROLL_P, MC_PITCH_P, MC_YAW_P [1/s]
    yaw_weight: float = 0.4  # MC_YAW_WEIGHT
    rate_max: Vec3 = (math.radians(220.0), math.radians(220.0), math.radians(200.0))  # MC_*RATE_MAX
    rate_p: Vec3 = (0.15, 0.15, 0.2)  # MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P
    rate_i: Vec3 = (0.2, 0.2, 0.1)  # MC_*RATE_I
    rate_d: Vec3 = (0.003, 0.003, 0.0)  # MC_*RATE_D
    rate_k: Vec3 = (1.0, 1.0, 1.0)  # MC_*RATE_K
    rate_ff: Vec3 = (0.0, 0.0, 0.0)  # MC_*RATE_FF
    int_lim: Vec3 = (0.3, 0.3, 0.3)  # MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM
    gyro_cutoff_hz: float = 40.0  # IMU_GYRO_CUTOFF
    dgyro_cutoff_hz: float = 30.0  # IMU_DGYRO_CUTOFF
    yaw_torque_cutoff_hz: float = 2.0  # MC_YAW_TQ_CUTOFF


class Px4State(NamedTuple):
    gyro: Array  # (n, 3) filtered body rates [rad/s]
    gyro_last: Array  # (n, 3) the last raw sample, for the derivative
    accel: Array  # (n, 3) filtered angular acceleration [rad/s^2]
    integral: Array  # (n, 3) rate integrators (normalized torque)
    yaw_torque: Array  # (n,) yaw torque after MC_YAW_TQ_CUTOFF


def new_px4_state(n: int) -> Px4State:
    z = np.zeros
    return Px4State(z((n, 3)), z((n, 3)), z((n, 3)), z((n, 3)), z(n))


@kernel
def lowpass_alpha(dt: float, cutoff_hz: float) -> float:
    """The weight of a new sample in a first-order low-pass (1 = no filter)."""
    if cutoff_hz <= 0.0:
        return 1.0
    return dt / (dt + 1.0 / (2.0 * math.pi * cutoff_hz))


@kernel
def px4_rate_setpoint(q: Quat, qd: Quat, g: Px4Gains) -> Vec:
    """AttitudeControl::update: body rate setpoint [rad/s] from the attitude q and the setpoint qd."""
    e_z = q_axis_z(q)
    e_z_d = q_axis_z(qd)
    tilt = q_between(e_z, e_z_d)
    # the tilt as a world-frame reduced desired attitude; with the thrust exactly opposite, the
    # full attitude control (it gives no yaw input anyway)
    opposite = abs(tilt[1]) > 1.0 - 1e-5 or abs(tilt[2]) > 1.0 - 1e-5
    qd_red = qd if opposite else q_mul(tilt, q)
    dyaw = q_canonical(q_mul(q_inv(qd_red), qd))
    w = min(max(dyaw[0], -1.0), 1.0)
    z = min(max(dyaw[3], -1.0), 1.0)
    yw = min(max(g.yaw_weight, 0.0), 1.0)
    qd_mix = q_mul(qd_red, (math.cos(yw * math.acos(w)), 0.0, 0.0, math.sin(yw * math.asin(z))))
    qe = q_canonical(q_mul(q_inv(q), qd_mix))
    kz = g.att_p[2] / yw if yw > 1e-4 else g.att_p[2]
    r0 = min(max(2.0 * qe[1] * g.att_p[0], -g.rate_max[0]), g.rate_max[0])
    r1 = min(max(2.0 * qe[2] * g.att_p[1], -g.rate_max[1]), g.rate_max[1])
    r2 = min(max(2.0 * qe[3] * kz, -g.rate_max[2]), g.rate_max[2])
    return (r0, r1, r2)


@kernel
def px4_control(
    st: Px4State, i: int, q: Quat, qd: Quat, gyro_raw: Vec, landed: bool, dt: float, g: Px4Gains
) -> Vec:
    """One pass of mc_att_control and mc_rate_control for vehicle i: normalized torque (-1..1)."""
    a_g = lowpass_alpha(dt, g.gyro_cutoff_hz)
    a_d = lowpass_alpha(dt, g.dgyro_cutoff_hz)
    for j in range(3):
        acc = (gyro_raw[j] - st.gyro_last[i, j]) / dt
        st.gyro_last[i, j] = gyro_raw[j]
        st.accel[i, j] += a_d * (acc - st.accel[i, j])
        st.gyro[i, j] += a_g * (gyro_raw[j] - st.gyro[i, j])
    rate_sp = px4_rate_setpoint(q, qd, g)
    out0 = 0.0
    out1 = 0.0
    out2 = 0.0
    for j in range(3):
        e = rate_sp[j] - st.gyro[i, j]
        k = g.rate_k[j]
        u = (
            k * g.rate_p[j] * e
            + st.integral[i, j]
            - k * g.rate_d[j] * st.accel[i, j]
            + g.rate_ff[j] * rate_sp[j]
        )
        if landed:
            st.integral[i, j] = 0.0  # PX4 integrates only in the air; it starts from zero on take-off
        else:
            # PX4's attenuation: a large rate error (a flip) must not wind the integral up
            f = e / math.radians(400.0)
            f = max(0.0, 1.0 - f * f)
            ii = st.integral[i, j] + f * k * g.rate_i[j] * e * dt
            st.integral[i, j] = min(max(ii, -g.int_lim[j]), g.int_lim[j])
        if j == 0:
            out0 = u
        elif j == 1:
            out1 = u
        else:
            out2 = u
    st.yaw_torque[i] += lowpass_alpha(dt, g.yaw_torque_cutoff_hz) * (out2 - st.yaw_torque[i])
    # The allocator cannot give more than full scale on an axis.
    return (min(max(out0, -1.0), 1.0), min(max(out1, -1.0), 1.0), min(max(st.yaw_torque[i], -1.0), 1.0))


@kernel
def px4_reset(st: Px4State, i: int, gyro_raw: Vec) -> None:
    """Disarmed or on the ground: filters on the current reading, integrals and outputs zero."""
    for j in range(3):
        st.gyro[i, j] = gyro_raw[j]
        st.gyro_last[i, j] = gyro_raw[j]
        st.accel[i, j] = 0.0
        st.integral[i, j] = 0.0
    st.yaw_torque[i] = 0.0
