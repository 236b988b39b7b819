"""The stateful laws that the flight loop uses (``LeaderRise``, ``AttitudeRise``, ``Ismc``),
stepped one tick at a time from Python, reproduce the fused simulator's run.

Same kernels, two drivers: this pins the class API to the numbers the paper tests check.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from quadlink.config import load_scenario
from quadlink.control import AttitudeRise, Ismc, LeaderRise, Limits
from quadlink.control.follower import formation_error
from quadlink.sim import simulate
from sitl_mock.disturbances import Loads
from sitl_mock.dynamics import GRAVITY, Airframe, mix, plant_params, rk4_point_mass, rk4_quad

PAPER = Path(__file__).resolve().parents[1] / "configs" / "paper.yaml"


def test_step_by_step_equals_fused_loop() -> None:
    s = replace(load_scenario(PAPER), duration_s=3.0, record_hz=1000.0)
    ref = simulate(s)
    a = s.airframe
    af = Airframe(
        a.mass_kg,
        a.inertia_kg_m2,
        a.drag_linear_n_s_m,
        a.drag_angular_n_m_s,
        a.arm_m,
        a.torque_coeff,
        a.thrust_coeff,
        a.rotor_speed_max_rad_s,
        a.rotors_reversible,
    )
    p = plant_params([af])
    g = s.gains
    weight = af.mass * GRAVITY
    lim = Limits(
        s.limits.max_tilt_rad, weight * s.limits.thrust_min_weight, weight * s.limits.thrust_max_weight
    )
    leader = LeaderRise(g.position, lim)
    att = AttitudeRise(g.attitude, g.td_r)
    ismc = Ismc(g.formation, n=6)
    d = s.disturbances
    one = np.ones((1, 3))
    loads_l = Loads(
        d.step_time_s,
        d.step_amplitude_n * one,
        d.torque_phase_s,
        d.torque_amplitude_nm * one,
        np.array(d.pulse_centers_s),
        d.pulse_width_s,
        0 * one,
        0 * one,
    )
    loads_f = Loads(
        d.step_time_s,
        np.zeros((6, 3)),
        d.torque_phase_s,
        np.zeros((6, 3)),
        np.array(d.pulse_centers_s),
        d.pulse_width_s,
        d.pulse_amplitude_m_s2 * np.ones((6, 3)),
        np.zeros((6, 3)),
    )
    xl = ref.x[0, :1].copy()
    xf = ref.x[0, 1:].copy()
    h = 1e-3
    residual = np.zeros((1, 3))
    for k in range(round(s.duration_s / h) + 1):
        t = k * h
        r = s.reference(np.array([t]))
        eta_d, u, _, _ = leader.update(t, r.pos - xl[:, 0:3], r.vel - xl[:, 3:6], r.yaw)
        d_off, d_rate = s.formation.offsets(np.array([t]))
        e, e_dot = formation_error(
            np.repeat(xl[:, 0:3], 6, 0),
            np.repeat(xl[:, 3:6], 6, 0),
            np.repeat(xl[:, 8], 6),
            np.repeat(xl[:, 11], 6),
            d_off[0],
            d_rate[0],
            xf[:, 0:3],
            xf[:, 3:6],
        )
        accel = ismc.update(t, e, e_dot)
        tau_cmd = att.update(t, eta_d, xl[:, 6:9], xl[:, 9:12], residual)
        u_act, tau_act, _ = mix(u, tau_cmd, p)
        residual = tau_cmd - tau_act
        if k < ref.t.size:
            assert ref.t[k] == pytest.approx(t)
            assert xl[0] == pytest.approx(ref.x[k, 0], abs=1e-9), k
            assert xf == pytest.approx(ref.x[k, 1:], abs=1e-9)
        rk4_quad(xl, t, h, u_act, tau_act, loads_l, p)
        rk4_point_mass(xf, t, h, accel, loads_f)
    assert ref.t[-1] == pytest.approx(3.0)
