"""The MAVLink link as ``quadlink fly`` meets it, inside the offline engine.

What a tick of the flight side sees and what reaches the vehicle, per vehicle row:

- the telemetry sample taken at the tick reaches the flight side ``delay +- jitter`` later, or
  is lost (probability ``loss``); a lost sample makes no setpoint (fly ticks on telemetry);
- the flight side predicts the sample over its loop delay ``horizon`` (fly's ``flight.prediction``
  with the delay TIMESYNC measures, ``loop_delay``), as ``fly.control.Kinematics.predicted`` does:
  piecewise on the accelerations of the setpoints sent, each acting from its tick plus the
  horizon, plus the bias observer's estimate of what they do not explain; the reference and the
  formation's slots are taken at the tick plus the horizon (the runner shifts the tables);
- the setpoint reaches the vehicle another ``delay +- jitter`` later, or is lost; the vehicle
  holds the last one that arrived, in the order they arrive (an autopilot does not reorder);
- over sitl_mock in lockstep (``flight.sim``: embedded, lockstep) the simulator applies packets
  on its 4 ms tick and reads answers at lockstep boundaries only, which lengthens every delayed
  loop to the next boundary (``loop_delay``): fly meets exactly that, and so does the engine.

Delays, jitter and loss are fleet-wide (a sweep batches samples that share them); the draws are
per row from a counter-based hash of the row's seed and the tick, so a copy's link is the same
whatever batch it flies in. Errors for the record are the true ones at the tick, as fly records
what the vehicles reported. The differences from fly, on purpose: the telemetry is sampled at
the outer rate in step with the ticks, and a tick whose telemetry is lost still steps the laws
(fly skips it: its integrators then take one step of twice the period).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from quadlink.control import kernel
from quadlink.control.constants import GRAVITY
from quadlink.control.follower import formation_error
from quadlink.control.inverter import thrust_vector

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

BIAS_TAU_S = 0.15  # fly.control.BiasObserver's time constant
MAX_PREDICTION_S = 0.25  # fly.control.MAX_PREDICTION_S
_M = 2147483647  # 2^31 - 1: products stay within int64, in numba and in plain numpy alike


class LinkParams(NamedTuple):
    on: bool
    up_s: float  # vehicle -> flight side delay
    down_s: float  # flight side -> vehicle delay
    jitter_s: float  # uniform +- around each delay
    loss: float  # probability, each direction
    horizon_s: float  # the prediction's horizon (0: no prediction)
    seed: IntArray  # (n,) each row's draws
    tick_s: float  # lockstep: the simulator's tick (packets are applied on it); 0: a real link
    answer_s: float  # lockstep: the period at whose boundaries answers are read


class LinkState(NamedTuple):
    due_step: IntArray  # (n, B) the plant step a setpoint in flight arrives at, -1 for none
    due_eta: Array  # (n, B, 3)
    due_u: Array  # (n, B)
    due_a: Array  # (n, B, 3) a point-mass follower's acceleration
    held_eta: Array  # (n, 3) what the vehicle holds
    held_u: Array  # (n,)
    held_a: Array  # (n, 3)
    sent_acc: Array  # (n, M, 3) world acceleration of the setpoints sent, by tick modulo M
    bias: Array  # (n, 3)
    prev_vel: Array  # (n, 3)
    prev_t: Array  # (n,) NaN: no telemetry yet
    x_true: Array  # (n, 12) the state while a tick sees the predicted one
    rx_x: Array  # (n, 12) the newest telemetry that arrived (taken at prev_t)


def no_link(n: int) -> tuple[LinkParams, LinkState]:
    off = LinkParams(False, 0.0, 0.0, 0.0, 0.0, 0.0, np.zeros(n, dtype=np.int64), 0.0, 0.0)
    return link_arrays(off, n, 1, 1)


@kernel
def _ceil_to(t: float, grid: float) -> float:
    return np.ceil(t / grid - 1e-9) * grid


@kernel
def loop_delay(t: float, up: float, down: float, tick_s: float, answer_s: float) -> float:
    """From a telemetry sample at t [s] to its setpoint acting, over legs of up and down [s].
    A real link (tick_s 0): up + down. sitl_mock in lockstep: a packet is applied on its tick
    grid, and the simulator reads the answers at the next lockstep boundary only (the one at
    t itself when there is no delay): 0.3 ms each way make a 24 ms loop at 50 Hz, as fly's
    TIMESYNC measures it."""
    if tick_s <= 0.0:
        return max(up, 0.0) + max(down, 0.0)
    t_up = _ceil_to(t + up, tick_s) if up > 0.0 else t
    t_read = _ceil_to(t_up, answer_s)
    t_act = _ceil_to(t_read + down, tick_s) if down > 0.0 else t_read
    return t_act - t


def link_arrays(p: LinkParams, n: int, max_steps: int, ticks_ahead: int) -> tuple[LinkParams, LinkState]:
    """max_steps: the longest loop delay in plant steps; ticks_ahead: ticks within the horizon."""
    b = max_steps + 1
    m = ticks_ahead + 2
    z = np.zeros
    st = LinkState(
        np.full((n, b), -1, dtype=np.int64), z((n, b, 3)), z((n, b)), z((n, b, 3)),
        z((n, 3)), z(n), z((n, 3)), z((n, m, 3)), z((n, 3)), z((n, 3)), np.full(n, np.nan),
        z((n, 12)), z((n, 12)),
    )  # fmt: skip
    return p, st


@kernel
def uniform(seed: int, tick: int, stream: int) -> float:
    """A draw in [0, 1) from (seed, tick, stream): Park-Miller steps mixed with xor-shifts."""
    z = (seed % _M + 1) % _M
    for v in (tick, stream, tick >> 31):
        z = ((z ^ (v % _M)) * 48271 + 1) % _M
        z = (z ^ (z >> 13)) % _M
        z = (z * 48271) % _M
        z = (z * 48271) % _M
    return z / _M


@kernel
def _acting(st: LinkState, i: int, tick: int, t: float, period: float, horizon: float) -> Array:
    """The acceleration of the newest setpoint sent that acts at t (sent at tick j, acting
    from j period + horizon), the oldest kept when none does yet."""
    m = st.sent_acc.shape[1]
    j = int(np.floor((t - horizon) / period + 1e-9))
    j = min(j, tick - 1)
    j = max(j, tick - m + 1, 0)
    return st.sent_acc[i, j % m]


@kernel
def before_tick(
    tick: int, t: float, period: float, n_leaders: int, p: LinkParams, st: LinkState, x: Array
) -> None:
    """Bias observer on the leaders' telemetry that arrives (fly observes only the leader's),
    and x replaced by what each row's tick sees: the newest telemetry that arrived, predicted
    to the tick plus the horizon (x_true keeps the state). A tick whose sample is lost works
    on the one before, predicted over the longer span, as fly's next tick would."""
    st.x_true[:, :] = x
    n = x.shape[0]
    for i in range(n):
        if not uniform(p.seed[i], tick, 0) < p.loss or np.isnan(st.prev_t[i]):
            dt = t - st.prev_t[i]
            if i < n_leaders and 0.0 < dt < 0.25:
                cmd = _acting(st, i, tick, t - 0.5 * dt, period, p.horizon_s)
                for a in range(3):
                    measured = (x[i, 3 + a] - st.prev_vel[i, a]) / dt
                    st.bias[i, a] += min(1.0, dt / BIAS_TAU_S) * (measured - cmd[a] - st.bias[i, a])
            st.prev_t[i] = t
            st.prev_vel[i] = x[i, 3:6]
            st.rx_x[i] = x[i]
        x[i] = st.rx_x[i]
        if p.horizon_s > 0.0 or st.prev_t[i] < t:
            _predict(x, i, tick, st.prev_t[i], t + p.horizon_s, period, p.horizon_s, st)


@kernel
def _predict(
    x: Array, i: int, tick: int, t0: float, t_end: float, period: float, horizon: float, st: LinkState
) -> None:
    """Row i of x, a sample taken at t0, carried to t_end (at most MAX_PREDICTION_S on) as
    ``fly.control.Kinematics.predicted``: piecewise on the acceleration of the setpoint acting
    in each span (sent at tick j, acting from j period + horizon), plus the bias estimate."""
    t1 = min(t_end, t0 + MAX_PREDICTION_S)
    a0 = t0
    j = int(np.ceil((t0 - horizon) / period - 1e-9))
    while a0 < t1:
        ts = j * period + horizon
        b = t1 if (j >= tick or ts >= t1) else max(ts, a0)
        if b > a0:
            acc = _acting(st, i, tick, a0, period, horizon)
            d = b - a0
            for a in range(3):
                ai = acc[a] + st.bias[i, a]
                x[i, a] += x[i, 3 + a] * d + 0.5 * ai * d * d
                x[i, 3 + a] += ai * d
            a0 = b
        j += 1
    x[i, 8] += x[i, 11] * (t1 - t0)


@kernel
def true_errors(
    x: Array, n_leaders: int, leader_of: IntArray, ref_pos: Array, offset: Array, offset_rate: Array
) -> Array:
    """Leader tracking and follower formation errors of the true state, ref_pos (nL, 3) and
    the offsets (nF, 3) at the tick itself."""
    nL = n_leaders
    err = np.empty((x.shape[0], 3))
    err[:nL] = ref_pos - x[:nL, 0:3]
    if x.shape[0] > nL:
        li = leader_of
        e, _ = formation_error(
            x[li, 0:3], x[li, 3:6], x[li, 8], x[li, 11], offset, offset_rate, x[nL:, 0:3], x[nL:, 3:6]
        )
        err[nL:] = e
    return err


@kernel
def after_tick(
    k: int,
    tick: int,
    h: float,
    n_leaders: int,
    n_quads: int,
    hover: Array,
    p: LinkParams,
    st: LinkState,
    x: Array,
    eta_d: Array,
    u_cmd: Array,
    a_cmd: Array,
) -> None:
    """The state back; each row's new setpoint sent on its way (or lost) and the vehicle's
    held one put back until it arrives."""
    x[:, :] = st.x_true
    n = x.shape[0]
    nL = n_leaders
    b = st.due_step.shape[1]
    m = st.sent_acc.shape[1]
    acc = np.empty(3)
    for i in range(n):
        if i < n_quads:
            v = thrust_vector(eta_d[i : i + 1], u_cmd[i : i + 1])[0]
            for a in range(3):
                acc[a] = v[a] * GRAVITY / hover[i]
            acc[2] -= GRAVITY
        else:
            acc[:] = a_cmd[i - nL]
        lost_up = uniform(p.seed[i], tick, 0) < p.loss
        if lost_up:  # nothing was sent: the schedule holds the previous setpoint
            st.sent_acc[i, tick % m] = st.sent_acc[i, (tick - 1) % m] if tick > 0 else acc
        else:
            st.sent_acc[i, tick % m] = acc
        lost_down = uniform(p.seed[i], tick, 1) < p.loss
        if not (lost_up or lost_down):
            up = p.up_s + p.jitter_s * (2.0 * uniform(p.seed[i], tick, 2) - 1.0)
            down = p.down_s + p.jitter_s * (2.0 * uniform(p.seed[i], tick, 3) - 1.0)
            late = loop_delay(k * h, up, down, p.tick_s, p.answer_s)
            due = k + min(max(int(np.round(late / h)), 0), b - 1)
            slot = due % b
            st.due_step[i, slot] = due
            st.due_eta[i, slot] = eta_d[i]
            st.due_u[i, slot] = u_cmd[i]
            if i >= nL:
                st.due_a[i, slot] = a_cmd[i - nL]
        if k == 0:  # before the first arrival the vehicle holds the first setpoint
            st.held_eta[i] = eta_d[i]
            st.held_u[i] = u_cmd[i]
            if i >= nL:
                st.held_a[i] = a_cmd[i - nL]
        eta_d[i] = st.held_eta[i]
        u_cmd[i] = st.held_u[i]
        if i >= nL:
            a_cmd[i - nL] = st.held_a[i]


@kernel
def deliver(k: int, n_leaders: int, st: LinkState, eta_d: Array, u_cmd: Array, a_cmd: Array) -> None:
    """The setpoints arriving at step k become what the vehicles hold."""
    b = st.due_step.shape[1]
    slot = k % b
    for i in range(eta_d.shape[0]):
        if st.due_step[i, slot] != k:
            continue
        st.held_eta[i] = st.due_eta[i, slot]
        st.held_u[i] = st.due_u[i, slot]
        eta_d[i] = st.held_eta[i]
        u_cmd[i] = st.held_u[i]
        if i >= n_leaders:
            st.held_a[i] = st.due_a[i, slot]
            a_cmd[i - n_leaders] = st.held_a[i]
