"""The autopilot's own attitude and thrust path (``attitude: autopilot``), batched over the fleet.

What a vehicle without quadlink's companion does with an attitude and thrust setpoint (the
ATTITUDE mode's, or the POSITION and CLIMB_RATE modes' own loops' output): its autopilot's
attitude and rate controllers at the autopilot's loop rate (``px4_attitude``,
``ardupilot_attitude``), their normalized outputs mapped to torque, the throttle through the
vehicle's thrust curve (``motors``), and both through the motors' first-order lag; the plant
then takes them through the mixer as it takes the companion's.

Normalized output -> torque. Roll and pitch: +-1 is the airframe's whole differential thrust,
2 d f_max (the scale SET_ACTUATOR_CONTROL_TARGET uses here too): an autopilot's rate controller
saturates where the rotors do. Yaw: +-1 is YAW_ACCEL_PER_UNIT of yaw acceleration (J_z times it,
at most what the rotors make). The airframe's rotor yaw authority would be the consistent
choice, but the paper's rotors have k_c / K_T = 0.21 m, ten times a real propeller's, and with
that (8.3 N m, 640 rad/s^2 for the paper's vehicle) the stock yaw gains, behind their 2-2.5 Hz
yaw filters and the motor lag, diverge; between 60 and 150 rad/s^2 both autopilots' yaw steps
are well damped, and 100 rad/s^2 is chosen.

The controllers compute body-frame torques, as the autopilots do; the paper's plant takes its
torque on the Euler axes (J eta'' = tau, Eq. 9), so the body torque is handed over as the Euler
torque that gives the body angular acceleration the controller asked for.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from quadlink.control import inline_kernel
from quadlink.plant.dynamics import GRAVITY, PlantParams

from .ardupilot_attitude import ArduGains, ArduState, angle_boost, ardu_control, ardu_reset, new_ardu_state
from .motors import MotorParams, ardupilot_motors, px4_motors, spooled_ratio, throttle_for, thrust_ratio
from .px4_attitude import Px4Gains, Px4State, new_px4_state, px4_control, px4_reset
from .quaternion import body_rates, euler_of_body, q_of_euler

Array = NDArray[np.float64]

PATH_COMPANION = 0  # the vehicle hosts quadlink's companion: vehicle.advance's own path
PATH_PX4 = 1
PATH_ARDUPILOT = 2

# the control modes of sitl_mock.vehicle (duplicated: vehicle imports this module)
_IDLE, _ATTITUDE, _TORQUE = 0, 1, 2

LOOP_HZ = 400.0  # ArduPilot SCHED_LOOP_RATE; PX4 runs its rate loop per gyro sample, IMU_GYRO_RATEMAX 400 Hz
YAW_ACCEL_PER_UNIT = 150.0  # rad/s^2 for a yaw output of 1 (chosen, see above)


class PathParams(NamedTuple):
    kind: int  # PATH_COMPANION, PATH_PX4 or PATH_ARDUPILOT, fleet-wide
    every: int  # physics steps per controller pass
    dt: float  # the controller period [s]
    px4: Px4Gains
    ardu: ArduGains
    motors: MotorParams
    yaw_accel: float


class PathState(NamedTuple):
    px4: Px4State
    ardu: ArduState
    out: Array  # (n, 3) the controllers' normalized torque, held between passes
    wait: Array  # (n,) physics steps until the next controller pass
    thrust: Array  # (n,) thrust after the motor lag [N]
    torque: Array  # (n, 3) body torque after the motor lag [N m]
    spin_up: Array  # (n,) ArduPilot spool: 0..1 of spin_min
    limit: Array  # (n,) ArduPilot spool: the throttle ceiling
    drained: Array  # (n,) V the battery has dropped (ArduPilot)
    weight: Array  # (n,) N the thrust curve was calibrated for (NaN: the plant's own weight)


class AutopilotPath(NamedTuple):
    p: PathParams
    s: PathState


def new_path(kind: int, n: int, physics_hz: float, weight: Array | None = None) -> AutopilotPath:
    """weight (n,) [N]: what each vehicle's thrust curve hovers (None: its own weight; a vehicle
    with an unknown payload is heavier than its curve)."""
    every = max(1, round(physics_hz / LOOP_HZ))  # the nearest whole number of physics steps
    motors = ardupilot_motors() if kind == PATH_ARDUPILOT else px4_motors()
    z = np.zeros
    p = PathParams(kind, every, every / physics_hz, Px4Gains(), ArduGains(), motors, YAW_ACCEL_PER_UNIT)
    w = np.full(n, np.nan) if weight is None else np.asarray(weight, dtype=np.float64).copy()
    s = PathState(new_px4_state(n), new_ardu_state(n), z((n, 3)), z(n), z(n), z((n, 3)), z(n), z(n), z(n), w)
    return AutopilotPath(p, s)


def nominal_thrust_ratio(path: AutopilotPath, throttle: float) -> float:
    """Thrust over weight a throttle gives on a fresh vehicle (what ATTITUDE_TARGET reports)."""
    return float(thrust_ratio(throttle, 0.0, path.p.motors))


@inline_kernel  # called once per physics step: inlined into the fleet's loop
def path_step(
    mode: Array,
    x: Array,
    landed: Array,
    ground_z: Array,
    crashed: Array,
    sp_eta: Array,
    sp_thrust: Array,
    sp_throttle: Array,
    path: AutopilotPath,
    plant: PlantParams,
    h: float,
    thrust_out: Array,
    torque_out: Array,
) -> None:
    """One physics step of every vehicle's autopilot path: thrust [N] and Euler-axis torque [N m]
    into thrust_out and torque_out (rows in IDLE or TORQUE mode are left alone)."""
    p = path.p
    st = path.s
    mp = p.motors
    ardu = p.kind == PATH_ARDUPILOT
    lag = 1.0 - np.exp(-h / mp.tau)
    for i in range(x.shape[0]):
        m = mode[i]
        if m == _TORQUE:
            continue
        roll, pitch = x[i, 6], x[i, 7]
        q = q_of_euler(roll, pitch, x[i, 8])
        gyro = body_rates(roll, pitch, x[i, 9], x[i, 10], x[i, 11])
        if m == _IDLE or crashed[i] == 1.0:  # disarmed: everything at rest, the spool too
            px4_reset(st.px4, i, gyro)
            ardu_reset(st.ardu, i, q, gyro)
            st.out[i] = 0.0
            st.wait[i] = 0.0
            st.thrust[i] = 0.0
            st.torque[i] = 0.0
            st.spin_up[i] = 0.0
            st.limit[i] = 0.0
            continue
        grounded = landed[i] == 1.0
        # Still on its legs while the thrust builds: the attitude is controlled, but nothing
        # integrates (PX4's land detector, ArduPilot's I terms reset until it has lifted off).
        touching = x[i, 2] <= ground_z[i] + 1e-6
        weight = plant.mass[i] * GRAVITY if np.isnan(st.weight[i]) else st.weight[i]
        if m == _ATTITUDE:
            throttle = sp_throttle[i]
            if ardu and p.ardu.angle_boost:
                throttle = angle_boost(throttle, roll, pitch)
            throttle = min(max(throttle, 0.0), 1.0)
        else:  # the autopilot's own position or climb-rate loop asked for newtons
            throttle = throttle_for(sp_thrust[i] / weight, mp)
        if st.wait[i] <= 0.0:
            qd = q_of_euler(sp_eta[i, 0], sp_eta[i, 1], sp_eta[i, 2])
            if grounded:  # on its legs: nothing to control, nothing to integrate
                px4_reset(st.px4, i, gyro)
                ardu_reset(st.ardu, i, q, gyro)
                st.out[i] = 0.0
            elif ardu:
                u = ardu_control(st.ardu, i, q, qd, gyro, p.dt, p.ardu)
                st.out[i, 0], st.out[i, 1], st.out[i, 2] = u[0], u[1], u[2]
                if touching:
                    st.ardu.integral[i] = 0.0
            else:
                u = px4_control(st.px4, i, q, qd, gyro, touching, p.dt, p.px4)
                st.out[i, 0], st.out[i, 1], st.out[i, 2] = u[0], u[1], u[2]
            st.wait[i] = p.every
        st.wait[i] -= 1.0
        if ardu:
            st.drained[i] += h * mp.drain_v * (st.thrust[i] / weight) ** 1.5
            unlimited = throttle > 0.0 or not grounded
            ratio = spooled_ratio(st.spin_up, st.limit, i, throttle, unlimited, st.drained[i], h, mp)
        else:
            ratio = thrust_ratio(throttle, 0.0, mp)
        rp_full = 2.0 * plant.arm[i] * plant.rotor_max[i]
        yaw_full = min(plant.inertia[i, 2] * p.yaw_accel, 4.0 * plant.yaw_per_thrust[i] * plant.rotor_max[i])
        st.thrust[i] += lag * (weight * ratio - st.thrust[i])
        st.torque[i, 0] += lag * (st.out[i, 0] * rp_full - st.torque[i, 0])
        st.torque[i, 1] += lag * (st.out[i, 1] * rp_full - st.torque[i, 1])
        st.torque[i, 2] += lag * (st.out[i, 2] * yaw_full - st.torque[i, 2])
        # body torque -> the Euler-axis torque of the same angular acceleration
        jx, jy, jz = plant.inertia[i, 0], plant.inertia[i, 1], plant.inertia[i, 2]
        acc = euler_of_body(roll, pitch, (st.torque[i, 0] / jx, st.torque[i, 1] / jy, st.torque[i, 2] / jz))
        thrust_out[i] = st.thrust[i]
        torque_out[i, 0] = jx * acc[0]
        torque_out[i, 1] = jy * acc[1]
        torque_out[i, 2] = jz * acc[2]
