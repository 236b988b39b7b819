"""A fleet of simulated vehicles: the plant, the attitude loop each vehicle flies, the autopilot's
own position controller, and solid ground, stepped together.

Each vehicle is in one control mode (``mode``), set by the autopilot (``autopilot``):

- IDLE: disarmed or motors stopped; no thrust.
- ATTITUDE: an attitude + thrust setpoint, tracked by the vehicle's attitude path.
- TORQUE: body torque and thrust from outside (``quadlink companion``), straight to the mixer.
- POSITION: the autopilot's own position controller (hold, takeoff, land) feeds the attitude
  path, as PX4's and ArduPilot's position controllers feed their attitude loops.
- CLIMB_RATE: attitude from the setpoint, thrust from a vertical-speed loop on
  ``vel_target[2]`` (how ArduPilot GUIDED reads SET_ATTITUDE_TARGET thrust by default).

The attitude path is the fleet's (``sitl_mock.attitude``): the autopilot's own attitude and rate
controllers, thrust curve and motors (``attitude: autopilot``), or the companion loop a vehicle
carrying quadlink hosts (``attitude: companion``): the tracking differentiator on the held
setpoint and the attitude RISE (quadlink.control, Eq. 12-14, 42-51), or a plain PD attitude loop
(the ``stock`` companion), at the physics rate, thrust as commanded.

Frames are the plant's (ENU, FLU, Euler ZYX); sitl_mock.frames converts at the wire.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from quadlink.control import inline_kernel, kernel
from quadlink.control.attitude import attitude_pd, attitude_rise
from quadlink.control.differentiator import wrap_pi
from quadlink.control.inverter import invert, limit_thrust_vector
from quadlink.plant.disturbances import Loads
from quadlink.plant.dynamics import GRAVITY, PlantParams, mix, rk4_quad

from .attitude import PATH_COMPANION, AutopilotPath, new_path, path_step

Array = NDArray[np.float64]

IDLE = 0
ATTITUDE = 1
TORQUE = 2
POSITION = 3
CLIMB_RATE = 4  # attitude setpoint, thrust from a climb-rate loop (ArduPilot GUIDED's default)

COMPANION_RISE = 0
COMPANION_PD = 1

CRASH_SPEED = 3.0  # m/s: touching down faster than this is a crash
VEL_KI = 2.0  # 1/s^2: POSITION mode's velocity integral gain
GROUND_TILT_MAX = 0.8  # rad: the most a vehicle leans on its legs while taking off
GROUND_HOLD_M = 0.1  # m: a POSITION target this close above the ground is no take-off
CRASH_TILT = 1.0  # rad: touching down tilted more than this is a crash


class CompanionGains(NamedTuple):
    gamma: Array
    delta: Array
    ks: Array
    beta: Array
    td_r: float
    kp: Array  # the stock PD loop
    kd: Array


class PositionGains(NamedTuple):
    """The autopilot's own position loop: a = kp e + kd de/dt, limited in tilt and climb."""

    kp: Array
    kd: Array
    tilt_max: float
    speed_max: float  # m/s, horizontal and vertical


class FleetState(NamedTuple):
    x: Array  # (n, 12) plant state
    mode: Array  # (n,) one of IDLE, ATTITUDE, TORQUE, POSITION
    companion: Array  # (n,) COMPANION_RISE or COMPANION_PD
    sp_eta: Array  # (n, 3) attitude setpoint (ENU/FLU Euler)
    sp_thrust: Array  # (n,) N
    sp_throttle: Array  # (n,) normalized, ATTITUDE mode on the autopilot path (its thrust curve)
    sp_torque: Array  # (n, 3) N m (TORQUE mode)
    pos_target: Array  # (n, 3) POSITION mode target, world ENU
    vel_target: Array  # (n, 3) feed-forward velocity (land, takeoff)
    yaw_target: Array  # (n,)
    td_x1: Array
    td_x2: Array
    att_int: Array
    att_e20: Array
    att_res: Array
    ground_z: Array  # (n,) m
    landed: Array  # (n,) 0/1
    crashed: Array  # (n,) 0/1
    u: Array  # (n,) thrust produced, N
    tau: Array  # (n, 3) torque produced, N m
    vel_int: Array  # (n, 3) POSITION mode: integral of the velocity error [m/s s]


def new_state(spawn_enu: Array, yaw: Array) -> FleetState:
    n = spawn_enu.shape[0]
    z = np.zeros
    x = z((n, 12))
    x[:, 0:3] = spawn_enu
    x[:, 8] = yaw
    return FleetState(
        x=x,
        mode=z(n),
        companion=z(n),
        sp_eta=z((n, 3)),
        sp_thrust=z(n),
        sp_throttle=z(n),
        sp_torque=z((n, 3)),
        pos_target=spawn_enu.copy(),
        vel_target=z((n, 3)),
        yaw_target=np.asarray(yaw, dtype=np.float64).copy(),
        td_x1=z((n, 3)),
        td_x2=z((n, 3)),
        att_int=z((n, 3)),
        att_e20=z((n, 3)),
        att_res=z((n, 3)),
        ground_z=spawn_enu[:, 2].copy(),
        landed=np.ones(n),
        crashed=z(n),
        u=z(n),
        tau=z((n, 3)),
        vel_int=z((n, 3)),
    )


@kernel
def _restart_companion(s: FleetState, i: int, g: CompanionGains) -> None:
    s.td_x1[i] = s.sp_eta[i]
    s.td_x2[i] = 0.0
    s.att_int[i] = 0.0
    s.att_res[i] = 0.0
    err = wrap_pi(s.sp_eta[i : i + 1] - s.x[i : i + 1, 6:9])
    s.att_e20[i] = -s.x[i, 9:12] + g.gamma * err[0]


@kernel
def _position_setpoints(
    s: FleetState, pg: PositionGains, p: PlantParams, h: float, idle_on_legs: bool
) -> None:
    n = s.x.shape[0]
    for i in range(n):
        if s.mode[i] != POSITION:
            continue
        if idle_on_legs and _idle_on_legs(s, i):
            continue
        v = np.empty((1, 3))
        for j in range(3):
            e = s.pos_target[i, j] - s.x[i, j]
            v_cmd = min(max(pg.kp[j] * e / max(pg.kd[j], 1e-9), -pg.speed_max), pg.speed_max)
            v_cmd += s.vel_target[i, j]
            # PI on velocity, as PX4's and ArduPilot's: a steady force (wind, the paper's
            # step) must not keep a landing vehicle up. Held on the ground, bounded.
            if s.landed[i] == 0.0:
                s.vel_int[i, j] = min(max(s.vel_int[i, j] + (v_cmd - s.x[i, 3 + j]) * h, -2.0), 2.0)
            v[0, j] = pg.kd[j] * (v_cmd - s.x[i, 3 + j]) + VEL_KI * s.vel_int[i, j]
        v[0, 2] += GRAVITY
        for j in range(3):
            v[0, j] *= p.mass[i]
        weight = p.mass[i] * GRAVITY
        v_lim, _ = limit_thrust_vector(v, pg.tilt_max, 0.1 * weight, 2.0 * weight)
        eta, u = invert(v_lim, s.yaw_target[i : i + 1])
        s.sp_eta[i] = eta[0]
        s.sp_thrust[i] = u[0]


@kernel
def _idle_on_legs(s: FleetState, i: int) -> bool:
    """On the ground with no take-off asked for (a hold, a landing's end), the autopilot's own
    loop idles the motors, level, as PX4's take-off handling and ArduPilot's land detector keep
    a vehicle until it is asked to climb: holding its weight on its legs instead left the
    autopilot path's motor lag spun up by however long it had stood armed (the companion path,
    thrust as commanded, keeps its old ground hold: tests/companion_reference.py)."""
    if s.landed[i] == 0.0 or s.pos_target[i, 2] > s.ground_z[i] + GROUND_HOLD_M or s.vel_target[i, 2] > 0.0:
        return False
    s.sp_eta[i, 0] = 0.0
    s.sp_eta[i, 1] = 0.0
    s.sp_eta[i, 2] = s.yaw_target[i]
    s.sp_thrust[i] = 0.0
    return True


@kernel
def _climb_rate_thrust(s: FleetState, pg: PositionGains, p: PlantParams) -> None:
    for i in range(s.x.shape[0]):
        if s.mode[i] != CLIMB_RATE:
            continue
        a = GRAVITY + pg.kd[2] * (s.vel_target[i, 2] - s.x[i, 5])
        tilt = max(np.cos(s.x[i, 6]) * np.cos(s.x[i, 7]), 0.5)
        s.sp_thrust[i] = min(max(p.mass[i] * a / tilt, 0.0), 2.0 * p.mass[i] * GRAVITY)


@kernel
def _ground(s: FleetState, p: PlantParams) -> None:
    for i in range(s.x.shape[0]):
        if s.x[i, 2] > s.ground_z[i]:
            s.landed[i] = 0.0
            continue
        tilt = np.arccos(min(1.0, np.cos(s.x[i, 6]) * np.cos(s.x[i, 7])))
        taking_off = s.sp_thrust[i] > p.mass[i] * GRAVITY and (s.mode[i] == ATTITUDE or s.mode[i] == TORQUE)
        if s.landed[i] == 0.0 and (s.x[i, 5] < -CRASH_SPEED or (tilt > CRASH_TILT and not taking_off)):
            s.crashed[i] = 1.0
        s.x[i, 2] = s.ground_z[i]
        s.x[i, 3] = 0.0
        s.x[i, 4] = 0.0
        if taking_off and s.crashed[i] == 0.0:
            # Taking off with a tilted setpoint: the ground holds the height (and friction
            # the place) while the attitude loop turns the vehicle; it leaves once the
            # thrust's vertical part lifts it. Levelling it at every touch would pin it down.
            # The legs stop it at GROUND_TILT_MAX: beyond, it would tip over, not take off.
            s.x[i, 5] = max(s.x[i, 5], 0.0)
            if tilt > GROUND_TILT_MAX:
                k = GROUND_TILT_MAX / tilt
                s.x[i, 6] *= k
                s.x[i, 7] *= k
                s.x[i, 9] = 0.0
                s.x[i, 10] = 0.0
            s.landed[i] = 0.0
            continue
        for j in (5, 6, 7, 9, 10, 11):
            s.x[i, j] = 0.0
        s.landed[i] = 1.0 if s.u[i] <= p.mass[i] * GRAVITY else 0.0


@kernel
def advance_path(
    t0: float,
    steps: int,
    h: float,
    s: FleetState,
    g: CompanionGains,
    pg: PositionGains,
    p: PlantParams,
    loads: Loads,
    path: AutopilotPath,
) -> float:
    """Step the fleet ``steps`` times by h [s] from t0 on ``path`` (sitl_mock.attitude); returns
    the new time."""
    n = s.x.shape[0]
    t = t0
    companion = path.p.kind == PATH_COMPANION
    for _ in range(steps):
        _position_setpoints(s, pg, p, h, not companion)
        _climb_rate_thrust(s, pg, p)
        thrust = np.empty(n)
        torque = np.empty((n, 3))
        if companion:
            _companion_commands(s, g, h, thrust, torque)
        else:
            path_step(
                s.mode,
                s.x,
                s.landed,
                s.ground_z,
                s.crashed,
                s.sp_eta,
                s.sp_thrust,
                s.sp_throttle,
                path,
                p,
                h,
                thrust,
                torque,
            )
            for i in range(n):
                m = s.mode[i]
                if m == IDLE or s.crashed[i] == 1.0:
                    thrust[i] = 0.0
                    torque[i] = 0.0
                elif m == TORQUE:
                    thrust[i] = s.sp_thrust[i]
                    torque[i] = s.sp_torque[i]
                if s.landed[i] == 1.0:
                    torque[i] = 0.0  # the ground holds the attitude (see _companion_commands)
        u, tau, _ = mix(thrust, torque, p)
        s.att_res[:, :] = torque - tau
        s.u[:] = u
        s.tau[:, :] = tau
        rk4_quad(s.x, t, h, u, tau, loads, p)
        t += h
        _ground(s, p)
    return t


@inline_kernel  # called once per physics step: inlined into the fleet's loop
def _companion_commands(s: FleetState, g: CompanionGains, h: float, thrust: Array, torque: Array) -> None:
    """Thrust and torque of the companion path: the attitude RISE (or the stock PD) at the
    physics rate, thrust as commanded."""
    n = s.x.shape[0]
    for i in range(n):
        if s.landed[i] == 1.0 and s.mode[i] != TORQUE:
            _restart_companion(s, i, g)
    eta = s.x[:, 6:9]
    eta_dot = s.x[:, 9:12]
    tau_rise = attitude_rise(
        s.att_int,
        s.att_e20,
        s.td_x1,
        s.td_x2,
        s.sp_eta,
        eta,
        eta_dot,
        h,
        g.td_r,
        g.gamma,
        g.delta,
        g.ks,
        g.beta,
        s.att_res,
    )
    # The stock loop reads the differentiator just stepped (dt = 0 leaves it as it is);
    # only computed when some vehicle flies it.
    tau_pd = tau_rise
    if np.any(s.companion == COMPANION_PD):
        tau_pd = attitude_pd(s.td_x1.copy(), s.td_x2.copy(), s.sp_eta, eta, eta_dot, 0.0, g.td_r, g.kp, g.kd)
    for i in range(n):
        m = s.mode[i]
        if m == IDLE or s.crashed[i] == 1.0:
            thrust[i] = 0.0
            torque[i] = 0.0
        elif m == TORQUE:
            thrust[i] = s.sp_thrust[i]
            torque[i] = s.sp_torque[i]
        else:
            thrust[i] = s.sp_thrust[i]
            torque[i] = tau_rise[i] if s.companion[i] == COMPANION_RISE else tau_pd[i]
        if s.landed[i] == 1.0:
            # The ground holds the attitude: torque spent against it would only steal
            # collective thrust in the mixer (airmode) and pin a tilted take-off down.
            torque[i] = 0.0


def advance(
    t0: float,
    steps: int,
    h: float,
    s: FleetState,
    g: CompanionGains,
    pg: PositionGains,
    p: PlantParams,
    loads: Loads,
    path: AutopilotPath | None = None,
) -> float:
    """Step the fleet ``steps`` times by h [s] from t0 on its attitude path (the companion's
    when ``path`` is None); returns the new time. One compiled call for all the steps."""
    if path is None:
        path = new_path(PATH_COMPANION, s.x.shape[0], 1.0 / h)
    return advance_path(t0, steps, h, s, g, pg, p, loads, path)
