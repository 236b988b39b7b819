"""The stateful laws that the flight loop uses (``LeaderRise``, ``FollowerIsmc``, ``Ismc``,
``AttitudeRise``), stepped one tick at a time from Python, reproduce the fused simulator.

Same kernels, two drivers: this pins the class API to the numbers the paper tests check.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from quadlink.config.scenario import LimitsConfig, load_scenario
from quadlink.control import AttitudeRise, FollowerIsmc, Ismc, LeaderRise, Limits
from quadlink.control.follower import formation_error
from quadlink.plant.disturbances import Loads
from quadlink.plant.dynamics import GRAVITY, mix, plant_params, rk4_point_mass, rk4_quad
from quadlink.sim import simulate
from quadlink.sim.runner import airframe_of

PAPER = Path(__file__).resolve().parents[1] / "configs" / "paper.yaml"


def _loads(s, n: int, leader: bool) -> Loads:
    d = s.disturbances
    ones = np.ones((n, 3))
    return Loads(
        d.step_time_s,
        d.step_amplitude_n * ones * leader,
        d.torque_phase_s,
        d.torque_amplitude_nm * ones * leader,
        np.array(d.pulse_centers_s),
        d.pulse_width_s,
        d.pulse_amplitude_m_s2 * ones * np.asarray(d.pulse_axes) * (not leader),
        0 * ones,
    )


@pytest.mark.parametrize("followers", ["point-mass", "quadrotor"])
def test_step_by_step_equals_fused_loop(followers: str) -> None:
    # 12 s with a 45-degree tilt limit: through the first pulse, with the limits and the
    # anti-windup paths active.
    base = load_scenario(PAPER, followers=followers)
    s = replace(
        base,
        duration_s=12.0,
        record_hz=1000.0,
        limits=LimitsConfig(np.radians(45.0), 0.1, 3.0),
        disturbances=replace(base.disturbances, pulse_axes=(1.0, 1.0, 0.0)),
    )
    ref = simulate(s)
    quad = followers == "quadrotor"
    af = airframe_of(s)
    nq = 7 if quad else 1
    p = plant_params([af] * nq)
    g = s.gains
    w = af.mass * GRAVITY
    lim = Limits(s.limits.max_tilt_rad, w * s.limits.thrust_min_weight, w * s.limits.thrust_max_weight)
    leader = LeaderRise(g.position, lim)
    form = FollowerIsmc(g.formation, lim, np.full(6, w), n=6) if quad else Ismc(g.formation, n=6)
    att = AttitudeRise(g.attitude, g.td_r, n=nq)
    loads_q = _loads(s, 1, True)
    if quad:
        loads_q = loads_q._replace(
            **{
                k: np.vstack([getattr(loads_q, k), getattr(_loads(s, 6, False), k)])
                for k in ("step_amp", "torque_amp", "pulse_amp", "wind")
            }
        )
    loads_f = _loads(s, 6, False)
    x = ref.x[0].copy()
    h = 1e-3
    residual = np.zeros((nq, 3))
    for k in range(round(s.duration_s / h) + 1):
        t = k * h
        r = s.reference(np.array([t]))
        eta_l, u_l, _, _ = leader.update(t, r.pos - x[:1, 0:3], r.vel - x[:1, 3:6], r.yaw)
        d_off, d_rate = s.formation.offsets(np.array([t]))
        rep = np.repeat
        e, e_dot = formation_error(
            rep(x[:1, 0:3], 6, 0),
            rep(x[:1, 3:6], 6, 0),
            rep(x[:1, 8], 6),
            rep(x[:1, 11], 6),
            d_off[0],
            d_rate[0],
            x[1:, 0:3],
            x[1:, 3:6],
        )
        if quad:
            eta_f, u_f, _, _, _ = form.update(t, e, e_dot, np.repeat(r.yaw, 6))
            eta_d, u = np.vstack([eta_l, eta_f]), np.concatenate([u_l, u_f])
        else:
            accel = form.update(t, e, e_dot)
            eta_d, u = eta_l, u_l
        tau_cmd = att.update(t, eta_d, x[:nq, 6:9], x[:nq, 9:12], residual)
        u_act, tau_act, _ = mix(u, tau_cmd, p)
        residual = tau_cmd - tau_act
        if k < ref.t.size:
            assert ref.t[k] == pytest.approx(t)
            # Bit-level differences (kernels compiled for other array layouts) grow through the
            # saturated start of the quadrotor followers; 1e-6 is still far below any effect.
            assert x == pytest.approx(ref.x[k], rel=1e-6, abs=1e-6), k
        xq = x[:nq].copy()
        rk4_quad(xq, t, h, u_act, tau_act, loads_q, p)
        x[:nq] = xq
        if not quad:
            xf = x[1:].copy()
            rk4_point_mass(xf, t, h, accel, loads_f)
            x[1:] = xf
    assert ref.t[-1] == pytest.approx(12.0)
    if quad:
        assert (ref.flags[:, 1:] % 2 == 1).any(), "the tilt limit was never active"
