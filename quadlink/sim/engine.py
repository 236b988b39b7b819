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

from quadlink.control import inline_kernel, kernel
from quadlink.control.differentiator import td_law, wrap_angle, wrap_pi
from quadlink.control.follower import accel_cut, formation_error_row, thrust_vector_row
from quadlink.control.inverter import Vec3, invert_row, limit_row
from quadlink.control.ismc import ismc_law
from quadlink.control.pd import pd_step
from quadlink.control.rise import rise_law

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
    err_dot: Array  # (n, 3) its rate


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
def _leader_inputs(tick: int, c: Control, tb: Tables, s: State) -> None:
    """Every leader's tracking error and its rate, into s.err and s.err_dot."""
    for i in range(c.n_leaders):
        r = c.ref_of[i]
        for j in range(3):
            s.err[i, j] = tb.ref_pos[tick, r, j] - s.x[i, j]
            s.err_dot[i, j] = tb.ref_vel[tick, r, j] - s.x[i, 3 + j]


@kernel
def _follower_errors(tick: int, c: Control, tb: Tables, s: State) -> None:
    """Every follower's formation error and its rate, into s.err and s.err_dot."""
    nL = c.n_leaders
    x = s.x
    for f in range(x.shape[0] - nL):
        li = c.leader_of[f]
        o = c.offset_of[f]
        e, e_dot = formation_error_row(
            (x[li, 0], x[li, 1], x[li, 2]),
            (x[li, 3], x[li, 4], x[li, 5]),
            x[li, 8],
            x[li, 11],
            (tb.offset[tick, o, 0], tb.offset[tick, o, 1], tb.offset[tick, o, 2]),
            (tb.offset_rate[tick, o, 0], tb.offset_rate[tick, o, 1], tb.offset_rate[tick, o, 2]),
            (x[nL + f, 0], x[nL + f, 1], x[nL + f, 2]),
            (x[nL + f, 3], x[nL + f, 4], x[nL + f, 5]),
        )
        for j in range(3):
            s.err[nL + f, j] = e[j]
            s.err_dot[nL + f, j] = e_dot[j]


@inline_kernel
def _fly_row(i: int, yaw: float, tilt: Vec3, c: Control, s: State) -> Vec3:
    """Row i's thrust vector s.v_cmd[i] limited and inverted into its held setpoints;
    returns the limited vector. tilt is (tilt_max, its sine, its cosine)."""
    v = (s.v_cmd[i, 0], s.v_cmd[i, 1], s.v_cmd[i, 2])
    v_lim, s.flags[i] = limit_row(v, tilt[0], tilt[1], tilt[2], c.thrust_min[i], c.thrust_max[i])
    s.eta_d[i, 0], s.eta_d[i, 1], s.u_cmd[i] = invert_row(v_lim, yaw)
    s.eta_d[i, 2] = yaw
    return v_lim


@kernel
def _leaders_outer(tick: int, dt: float, tilt: Vec3, c: Control, tb: Tables, s: State) -> None:
    """The leaders' position law (RISE, or the PD baseline plus weight), limits, inverter."""
    for i in range(c.n_leaders):
        for j in range(3):
            if c.controller == RISE:
                s.pos_int[i, j], s.v_cmd[i, j] = rise_law(
                    s.pos_int[i, j], s.pos_e20[i, j], s.err[i, j], s.err_dot[i, j], dt,
                    c.lam[j], c.sigma[j], c.ks1[j], c.beta1[j], s.pos_res[i, j],
                )  # fmt: skip
            else:
                s.v_cmd[i, j] = pd_step(s.err[i, j], s.err_dot[i, j], c.kp_pos[j], c.kd_pos[j])
        if c.controller != RISE:
            s.v_cmd[i, 2] += c.hover_thrust[i]
        v_lim = _fly_row(i, tb.ref_yaw[tick, c.ref_of[i]], tilt, c, s)
        if c.controller == RISE:
            for j in range(3):
                s.pos_res[i, j] = s.v_cmd[i, j] - v_lim[j]


@kernel
def _follower_accels(dt: float, c: Control, s: State) -> None:
    """The followers' formation law (ISMC, or the PD baseline) into s.a_cmd."""
    nL = c.n_leaders
    for f in range(s.a_cmd.shape[0]):
        for j in range(3):
            e, e_dot = s.err[nL + f, j], s.err_dot[nL + f, j]
            if c.controller == RISE:
                s.p_hat[f, j], s.a_cmd[f, j] = ismc_law(
                    s.p_hat[f, j], e, e_dot, dt * c.adapt[j], c.mu[j], c.k[j], c.c[j], c.eps[j],
                    s.form_res[f, j],
                )  # fmt: skip
            else:
                s.a_cmd[f, j] = pd_step(e, e_dot, c.kp_form[j], c.kd_form[j])


@kernel
def _followers_outer(tick: int, tilt: Vec3, c: Control, tb: Tables, s: State) -> None:
    """Quadrotor followers: acceleration -> thrust vector by the hover calibration, limits
    (the ISMC's residual kept in acceleration units), inverter."""
    nL = c.n_leaders
    for f in range(s.a_cmd.shape[0]):
        i = nL + f
        hover = c.hover_thrust[i]
        v = thrust_vector_row((s.a_cmd[f, 0], s.a_cmd[f, 1], s.a_cmd[f, 2]), hover)
        s.v_cmd[i, 0], s.v_cmd[i, 1], s.v_cmd[i, 2] = v
        v_lim = _fly_row(i, tb.ref_yaw[tick, c.ref_of[c.leader_of[f]]], tilt, c, s)
        if c.controller == RISE:
            for j in range(3):
                s.form_res[f, j] = accel_cut(v[j], v_lim[j], hover)


@kernel
def outer_tick(tick: int, dt: float, c: Control, tb: Tables, s: State) -> None:
    """Leader and follower outer loops at one tick; writes the held setpoints in s.

    Row by row and element by element, with the same laws the flight loop's array kernels
    apply: an array expression here would allocate its result at every tick.
    """
    nL = c.n_leaders
    tilt = (c.tilt_max, np.sin(c.tilt_max), np.cos(c.tilt_max))
    _leader_inputs(tick, c, tb, s)
    if tick == 0:
        for i in range(nL):
            for j in range(3):
                s.pos_e20[i, j] = s.err_dot[i, j] + c.lam[j] * s.err[i, j]
    _leaders_outer(tick, dt, tilt, c, tb, s)
    if s.x.shape[0] == nL:
        return
    _follower_errors(tick, c, tb, s)
    _follower_accels(dt, c, s)
    if c.n_quads == nL:  # point-mass followers: the law's acceleration is the input
        s.v_cmd[nL:] = s.a_cmd
        return
    _followers_outer(tick, tilt, c, tb, s)


@kernel
def inner_tick(first: bool, dt: float, c: Control, s: State) -> None:
    """Differentiator + attitude law for every quadrotor row; writes the held torque.

    Element by element, as ``outer_tick``; the composition is ``attitude_errors``'."""
    x = s.x
    for i in range(c.n_quads):
        for j in range(3):
            eta_d, eta, eta_dot = s.eta_d[i, j], x[i, 6 + j], x[i, 9 + j]
            if first:
                s.td_x1[i, j] = eta_d
                s.td_x2[i, j] = 0.0
                s.att_e20[i, j] = -eta_dot + c.gamma[j] * wrap_angle(eta_d - eta)
            x1, x2, _ = td_law(s.td_x1[i, j], s.td_x2[i, j], wrap_angle(s.td_x1[i, j] - eta_d), c.td_r, dt)
            s.td_x1[i, j] = x1
            s.td_x2[i, j] = x2
            e1 = wrap_angle(eta_d - eta)
            e1_dot = x2 - eta_dot
            if c.controller == RISE:
                s.att_int[i, j], s.tau_cmd[i, j] = rise_law(
                    s.att_int[i, j], s.att_e20[i, j], e1, e1_dot, dt,
                    c.gamma[j], c.delta[j], c.ks2[j], c.beta2[j], s.att_res[i, j],
                )  # fmt: skip
            else:
                s.tau_cmd[i, j] = pd_step(e1, e1_dot, c.kp_att[j], c.kd_att[j])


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
