"""The fused closed loop of the offline simulator, compiled as one loop.

Sampled controllers on the RK4 plant, as on a real vehicle: the outer loops (leader
position law + inverter, follower formation law) tick every ``outer_every`` plant steps, the
inner loop (differentiator + attitude law) every ``inner_every``; both hold their outputs
(zero-order hold) between ticks. Vehicles are rows: leaders first, then followers. Only
arrays cross this boundary; ``quadlink.sim.runner`` builds them from a scenario.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from quadlink.control import kernel
from quadlink.control.attitude import attitude_pd, attitude_rise
from quadlink.control.differentiator import wrap_pi
from quadlink.control.follower import (
    accel_to_thrust_vector,
    follower_ismc_outer,
    formation_error,
)
from quadlink.control.inverter import invert, limit_thrust_vector
from quadlink.control.ismc import ismc_step
from quadlink.control.leader import leader_pd_outer, leader_rise_outer
from quadlink.control.pd import pd_step

from ..plant.disturbances import Loads
from ..plant.dynamics import PlantParams, mix, rk4_point_mass, rk4_quad
from .link import LinkParams, LinkState, after_tick, before_tick, deliver, true_errors
from .response import ResponseParams, ResponseState, respond

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

RISE = 0
PD = 1

OK = 0
NOT_FINITE = 1
ERROR_TOO_LARGE = 2

MIXER_SATURATED = 4.0


class Control(NamedTuple):
    """Gains, limits and wiring. Gain vectors are (3,); per-vehicle arrays are (n,)."""

    n_leaders: int
    n_quads: int  # rows [0, n_quads) are quadrotors, the rest point masses
    controller: int  # RISE or PD
    lam: Array
    sigma: Array
    ks1: Array
    beta1: Array
    gamma: Array
    delta: Array
    ks2: Array
    beta2: Array
    mu: Array
    k: Array
    c: Array
    eps: Array
    adapt: Array  # (3,) the ISMC's adaptive rate (1 in the paper): P steps by dt * adapt
    td_r: float
    kp_pos: Array
    kd_pos: Array
    kp_att: Array
    kd_att: Array
    kp_form: Array
    kd_form: Array
    tilt_max: float
    thrust_min: Array  # (n,) N
    thrust_max: Array  # (n,) N
    hover_thrust: Array  # (n,) N, the calibration a vehicle's outer loop uses
    leader_of: IntArray  # (nF,) row of each follower's leader
    ref_of: IntArray  # (nL,) reference table column of each leader
    offset_of: IntArray  # (nF,) offset table column of each follower
    diverge_error: float


class Tables(NamedTuple):
    """References and offsets sampled at every outer tick (n_ticks, columns, ...)."""

    ref_pos: Array
    ref_vel: Array
    ref_yaw: Array
    ref_yaw_rate: Array
    offset: Array
    offset_rate: Array


class State(NamedTuple):
    x: Array  # (n, 12) plant
    pos_int: Array  # (nL, 3) leader RISE integral
    pos_e20: Array
    pos_res: Array
    p_hat: Array  # (nF, 3) ISMC adaptive term
    form_res: Array
    att_int: Array  # (n, 3) attitude RISE integral
    att_e20: Array
    att_res: Array  # (n, 3) torque the rotors could not produce, N m
    td_x1: Array
    td_x2: Array
    eta_d: Array  # (n, 3) held attitude setpoint
    u_cmd: Array  # (n,) held thrust setpoint, N
    tau_cmd: Array  # (n, 3) held torque, N m
    v_cmd: Array  # (n, 3) thrust vector before limits (the leader's virtual input), N
    a_cmd: Array  # (nF, 3) follower acceleration command
    flags: Array  # (n,) limit flags
    err: Array  # (n, 3) tracking / formation error at the last outer tick


class Record(NamedTuple):
    t: Array  # (m,)
    x: Array  # (m, n, 12)
    err: Array  # (m, n, 3)
    att_err: Array  # (m, n, 3)
    eta_d: Array  # (m, n, 3)
    u: Array  # (m, n) thrust produced, N
    tau: Array  # (m, n, 3) torque produced, N m
    v: Array  # (m, n, 3)
    flags: Array  # (m, n)


@kernel
def _leader_inputs(tick: int, c: Control, tb: Tables, x: Array) -> tuple[Array, Array, Array]:
    nL = c.n_leaders
    e1 = np.empty((nL, 3))
    e1_dot = np.empty((nL, 3))
    yaw = np.empty(nL)
    for i in range(nL):
        r = c.ref_of[i]
        e1[i] = tb.ref_pos[tick, r] - x[i, 0:3]
        e1_dot[i] = tb.ref_vel[tick, r] - x[i, 3:6]
        yaw[i] = tb.ref_yaw[tick, r]
    return e1, e1_dot, yaw


@kernel
def _follower_errors(tick: int, c: Control, tb: Tables, x: Array) -> tuple[Array, Array, Array]:
    nL = c.n_leaders
    nF = x.shape[0] - nL
    pl = np.empty((nF, 3))
    vl = np.empty((nF, 3))
    yl = np.empty(nF)
    yrl = np.empty(nF)
    off = np.empty((nF, 3))
    off_rate = np.empty((nF, 3))
    yaw_d = np.empty(nF)
    for j in range(nF):
        li = c.leader_of[j]
        pl[j] = x[li, 0:3]
        vl[j] = x[li, 3:6]
        yl[j] = x[li, 8]
        yrl[j] = x[li, 11]
        off[j] = tb.offset[tick, c.offset_of[j]]
        off_rate[j] = tb.offset_rate[tick, c.offset_of[j]]
        yaw_d[j] = tb.ref_yaw[tick, c.ref_of[li]]
    e, e_dot = formation_error(pl, vl, yl, yrl, off, off_rate, x[nL:, 0:3], x[nL:, 3:6])
    return e, e_dot, yaw_d


@kernel
def outer_tick(tick: int, dt: float, c: Control, tb: Tables, s: State) -> None:
    """Leader and follower outer loops at one tick; writes the held setpoints in s."""
    nL = c.n_leaders
    nq = c.n_quads
    x = s.x
    e1, e1_dot, yaw = _leader_inputs(tick, c, tb, x)
    if tick == 0:
        s.pos_e20[:, :] = e1_dot + c.lam * e1
    if c.controller == RISE:
        eta_d, u, v, fl = leader_rise_outer(
            s.pos_int,
            s.pos_e20,
            s.pos_res,
            e1,
            e1_dot,
            yaw,
            dt,
            c.lam,
            c.sigma,
            c.ks1,
            c.beta1,
            c.tilt_max,
            c.thrust_min[:nL],
            c.thrust_max[:nL],
        )
    else:
        eta_d, u, v, fl = leader_pd_outer(
            e1,
            e1_dot,
            yaw,
            c.hover_thrust[:nL],
            c.kp_pos,
            c.kd_pos,
            c.tilt_max,
            c.thrust_min[:nL],
            c.thrust_max[:nL],
        )
    s.eta_d[:nL] = eta_d
    s.u_cmd[:nL] = u
    s.v_cmd[:nL] = v
    s.flags[:nL] = fl
    s.err[:nL] = e1
    if x.shape[0] == nL:
        return
    e, e_dot, yaw_f = _follower_errors(tick, c, tb, x)
    s.err[nL:] = e
    hover = c.hover_thrust[nL:]
    if nq == nL:  # point-mass followers: the law's acceleration is the input
        if c.controller == RISE:
            s.a_cmd[:, :] = ismc_step(s.p_hat, e, e_dot, dt * c.adapt, c.mu, c.k, c.c, c.eps, s.form_res)
        else:
            s.a_cmd[:, :] = pd_step(e, e_dot, c.kp_form, c.kd_form)
        s.v_cmd[nL:] = s.a_cmd
        return
    if c.controller == RISE:
        eta_f, u_f, a, v_f, fl_f = follower_ismc_outer(
            s.p_hat,
            s.form_res,
            e,
            e_dot,
            yaw_f,
            hover,
            dt * c.adapt,
            c.mu,
            c.k,
            c.c,
            c.eps,
            c.tilt_max,
            c.thrust_min[nL:],
            c.thrust_max[nL:],
        )
    else:
        a = pd_step(e, e_dot, c.kp_form, c.kd_form)
        v_f = accel_to_thrust_vector(a, hover)
        v_lim, fl_f = limit_thrust_vector(v_f, c.tilt_max, c.thrust_min[nL:], c.thrust_max[nL:])
        eta_f, u_f = invert(v_lim, yaw_f)
    s.a_cmd[:, :] = a
    s.eta_d[nL:] = eta_f
    s.u_cmd[nL:] = u_f
    s.v_cmd[nL:] = v_f
    s.flags[nL:] = fl_f


@kernel
def inner_tick(first: bool, dt: float, c: Control, s: State) -> None:
    """Differentiator + attitude law for every quadrotor row; writes the held torque."""
    nq = c.n_quads
    eta = s.x[:nq, 6:9]
    eta_dot = s.x[:nq, 9:12]
    if first:
        s.td_x1[:nq] = s.eta_d[:nq]
        s.td_x2[:nq] = 0.0
        s.att_e20[:nq] = -eta_dot + c.gamma * wrap_pi(s.eta_d[:nq] - eta)
    if c.controller == RISE:
        tau = attitude_rise(
            s.att_int[:nq],
            s.att_e20[:nq],
            s.td_x1[:nq],
            s.td_x2[:nq],
            s.eta_d[:nq],
            eta,
            eta_dot,
            dt,
            c.td_r,
            c.gamma,
            c.delta,
            c.ks2,
            c.beta2,
            s.att_res[:nq],
        )
    else:
        tau = attitude_pd(
            s.td_x1[:nq], s.td_x2[:nq], s.eta_d[:nq], eta, eta_dot, dt, c.td_r, c.kp_att, c.kd_att
        )
    s.tau_cmd[:nq] = tau


@kernel
def run_steps(
    k0: int,
    k1: int,
    h: float,
    outer_every: int,
    inner_every: int,
    rec_every: int,
    c: Control,
    tb: Tables,
    plant: PlantParams,
    loads_quad: Loads,
    loads_point: Loads,
    s: State,
    rec: Record,
    resume: bool,
    lp: LinkParams,
    ls: LinkState,
    tb_now: Tables,
    rp: ResponseParams,
    rs: ResponseState,
) -> tuple[int, int, int]:
    """Advance plant steps k0 .. k1-1; returns (status, step, vehicle row) at the first
    divergence, or (OK, k1, -1). resume: k0 is the step a divergence stopped at, whose
    controller ticks, record and check are done: only its plant step is left. With a link
    (``lp.on``, ``quadlink.sim.link``) tb is sampled a prediction horizon ahead of each tick
    and tb_now at the tick (the errors recorded); without one both are the same tables. With a
    response model (``rp.on``, ``quadlink.sim.response``) the quadrotors' attitude and thrust
    follow it instead of the attitude RISE."""
    nq = c.n_quads
    x = s.x
    n = x.shape[0]
    for k in range(k0, k1):
        t = k * h
        fresh = not (resume and k == k0)
        if fresh and k % outer_every == 0:
            tick = k // outer_every
            if lp.on:
                before_tick(tick, t, h * outer_every, c.n_leaders, lp, ls, x)
            outer_tick(tick, 0.0 if tick == 0 else h * outer_every, c, tb, s)
            if lp.on:
                after_tick(k, tick, h, c.n_leaders, nq, c.hover_thrust, lp, ls, x, s.eta_d, s.u_cmd, s.a_cmd)
                s.err[:, :] = true_errors(
                    x, c.n_leaders, c.leader_of, tb_now.ref_pos[tick][c.ref_of],
                    tb_now.offset[tick][c.offset_of], tb_now.offset_rate[tick][c.offset_of],
                )  # fmt: skip
        if lp.on:
            deliver(k, c.n_leaders, ls, s.eta_d, s.u_cmd, s.a_cmd)
        if rp.on:  # an autopilot's loop as its model: no torque, the model's thrust
            s.tau_cmd[:nq] = 0.0
            thrust = respond(k, h, rp, rs, s.eta_d[:nq], s.u_cmd[:nq], x[:nq]) if fresh else rs.u.copy()
            u, tau, sat = mix(thrust, s.tau_cmd[:nq], plant)
        else:
            if fresh and k % inner_every == 0:
                inner_tick(k == 0, 0.0 if k == 0 else h * inner_every, c, s)
            u, tau, sat = mix(s.u_cmd[:nq], s.tau_cmd[:nq], plant)
        s.att_res[:nq] = s.tau_cmd[:nq] - tau
        if fresh and k % rec_every == 0:
            m = k // rec_every
            rec.t[m] = t
            rec.x[m] = x
            rec.err[m] = s.err
            rec.att_err[m] = 0.0
            rec.att_err[m, :nq] = wrap_pi(s.eta_d[:nq] - x[:nq, 6:9])
            rec.eta_d[m] = s.eta_d
            rec.u[m] = 0.0
            rec.u[m, :nq] = u
            rec.tau[m] = 0.0
            rec.tau[m, :nq] = tau
            rec.v[m] = s.v_cmd
            rec.flags[m] = s.flags
            rec.flags[m, :nq] += MIXER_SATURATED * sat
            for i in range(n):
                for j in range(12):
                    if not np.isfinite(x[i, j]):
                        return NOT_FINITE, k, i
                e = s.err[i]
                if e[0] * e[0] + e[1] * e[1] + e[2] * e[2] > c.diverge_error * c.diverge_error:
                    return ERROR_TOO_LARGE, k, i
        rk4_quad(x[:nq], t, h, u, tau, loads_quad, plant)
        if nq < n:
            rk4_point_mass(x[nq:], t, h, s.a_cmd, loads_point)
    return OK, k1, -1
