"""An autopilot's attitude loop as its response model, inside the offline engine.

With ``attitude.loop: autopilot`` a real vehicle's own controller tracks the attitude and thrust
setpoints; ``quadlink characterize`` measures how (DESIGN.md s6), as a first order lag behind a
dead time (FOPDT, ``control.gain_rule.ResponseModel``). Here each quadrotor row's roll, pitch
and yaw follow its held setpoint through that model, and its thrust through the thrust model,
instead of through the paper's attitude RISE: the attitude is imposed on the plant at every
physics step (its rates as the model's), the torque is zero (the autopilot's loop is taken as
rejecting the torque disturbance), and the thrust goes through the rotors as before.

Per row: dead times in whole physics steps (a setpoint ring as long as the longest), time
constants [s]; the rows of a batch may differ (a sweep varies them copy by copy).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from quadlink.control import kernel
from quadlink.control.differentiator import wrap_pi

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]


class ResponseParams(NamedTuple):
    on: bool
    att_dead: IntArray  # (n,) physics steps
    att_alpha: Array  # (n,) 1 - exp(-h / tau): the lag's step
    thr_dead: IntArray
    thr_alpha: Array


class ResponseState(NamedTuple):
    ring_eta: Array  # (n, B, 3) the setpoints held, by step modulo B
    ring_u: Array  # (n, B)
    eta: Array  # (n, 3) the attitude the model gives
    u: Array  # (n,) the thrust it gives [N]
    started: Array  # (n,) 0 until the first step


def no_response(n: int) -> tuple[ResponseParams, ResponseState]:
    zi = np.zeros(n, dtype=np.int64)
    p = ResponseParams(False, zi, np.ones(n), zi.copy(), np.ones(n))
    return p, ResponseState(np.zeros((n, 1, 3)), np.zeros((n, 1)), np.zeros((n, 3)), np.zeros(n), np.zeros(n))


def response_arrays(
    dead_s: Array, tau_s: Array, thrust_dead_s: Array, thrust_tau_s: Array, h: float
) -> tuple[ResponseParams, ResponseState]:
    """Per-row models (n,) [s] at physics step h [s]."""
    n = dead_s.shape[0]
    att_dead = np.round(np.asarray(dead_s) / h).astype(np.int64)
    thr_dead = np.round(np.asarray(thrust_dead_s) / h).astype(np.int64)

    def alpha(tau: Array) -> Array:
        tau = np.asarray(tau, dtype=np.float64)
        return np.where(tau > 0.0, 1.0 - np.exp(-h / np.maximum(tau, 1e-12)), 1.0)

    b = int(max(att_dead.max(initial=0), thr_dead.max(initial=0))) + 1
    p = ResponseParams(True, att_dead, alpha(tau_s), thr_dead, alpha(thrust_tau_s))
    z = np.zeros
    return p, ResponseState(z((n, b, 3)), z((n, b)), z((n, 3)), z(n), z(n))


@kernel
def respond(
    k: int, h: float, p: ResponseParams, st: ResponseState, eta_d: Array, u_cmd: Array, x: Array
) -> Array:
    """One physics step of every row's model: its attitude and rates written into x (n, 12),
    the thrust it gives returned (n,)."""
    n = x.shape[0]
    b = st.ring_u.shape[1]
    for i in range(n):
        slot = k % b
        st.ring_eta[i, slot] = eta_d[i]
        st.ring_u[i, slot] = u_cmd[i]
        if st.started[i] == 0.0:  # the model starts where the vehicle is, at its setpoint's thrust
            st.eta[i] = x[i, 6:9]
            st.u[i] = u_cmd[i]
            st.started[i] = 1.0
        back = (k - min(p.att_dead[i], k)) % b
        for a in range(3):
            step = p.att_alpha[i] * wrap_pi(st.ring_eta[i, back, a] - st.eta[i, a])
            st.eta[i, a] = wrap_pi(st.eta[i, a] + step)
            x[i, 6 + a] = st.eta[i, a]
            x[i, 9 + a] = step / h
        back_u = (k - min(p.thr_dead[i], k)) % b
        st.u[i] += p.thr_alpha[i] * (st.ring_u[i, back_u] - st.u[i])
    return st.u.copy()
