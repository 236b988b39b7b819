"""RISE law (Eq. 15-17, 26 and 42-44, 51) in its integral form, against hand-worked values."""

import numpy as np
import pytest

from quadlink.control.gains import PAPER
from quadlink.control.rise import Rise, rise_step

G = PAPER.position  # lambda (2, 2, 1.5), sigma (1, 1, 1.5), Ks (4, 4, 12), beta (3, 3, 4)


def test_first_call_fixes_e2_0_and_returns_zero() -> None:
    law = Rise(G)
    out = law.update(0.0, np.array([0.1, 0.0, 0.0]), np.zeros(3))
    assert np.all(out == 0.0)
    assert law.e2_0 == pytest.approx(np.array([[0.2, 0.0, 0.0]]))


def test_second_call_matches_hand_computation() -> None:
    law = Rise(G)
    law.update(0.0, np.array([0.1, 0.0, 0.0]), np.zeros(3))
    out = law.update(0.01, np.array([0.1, 0.0, 0.2]), np.array([0.05, 0.0, 0.0]))
    # x: e2 = 0.05 + 2*0.1 = 0.25; (Ks+1)(e2 - e2_0) = 5*0.05 = 0.25;
    #    integral = 0.01 * (5*1*0.25 + 3 tanh 0.25) = 0.01 * 1.98475599 -> 0.26984756
    # z: e2 = 1.5*0.2 = 0.3; 13*0.3 = 3.9; integral = 0.01 * (13*1.5*0.3 + 4 tanh 0.3)
    #    = 0.01 * 7.01525045 -> 3.97015250
    assert out[0] == pytest.approx([0.26984756, 0.0, 3.97015250], abs=1e-8)


def test_integral_form_equals_eq26() -> None:
    """The closed-form (Ks+1)(e2 - e2(0)) term equals integrating (Ks+1) e3 of Eq. (26)."""
    dt = 1e-4
    t = np.arange(0.0, 2.0 + dt / 2, dt)
    e1 = np.stack([np.sin(t), 0.3 * np.cos(2 * t), t**2 / 4], axis=1)
    e1d = np.stack([np.cos(t), -0.6 * np.sin(2 * t), t / 2], axis=1)
    e1dd = np.stack([-np.sin(t), -1.2 * np.cos(2 * t), np.full_like(t, 0.5)], axis=1)
    e2 = e1d + G.lam * e1
    e3 = e1dd + G.lam * e1d + G.sigma * e2
    integrand = (G.ks + 1) * e3 + G.beta * np.tanh(e2)
    eq26 = np.sum(0.5 * (integrand[1:] + integrand[:-1]) * dt, axis=0)  # trapezoid
    law = Rise(G)
    for tk, a, b in zip(t, e1, e1d, strict=True):
        out = law.update(float(tk), a, b)
    assert out[0] == pytest.approx(eq26, rel=1e-3, abs=1e-3)


def test_anti_windup_holds_only_the_axis_pushing_into_the_limit() -> None:
    integral = np.zeros((1, 3))
    e2_0 = np.zeros((1, 3))
    e1 = np.array([[0.1, 0.1, 0.1]])
    residual = np.array([[0.5, -0.5, 0.0]])  # x pushes into the limit, y away from it
    rise_step(integral, e2_0, e1, np.zeros((1, 3)), 0.1, G.lam, G.sigma, G.ks, G.beta, residual)
    assert integral[0, 0] == 0.0
    assert integral[0, 1] > 0.0
    assert integral[0, 2] > 0.0


def test_time_going_backwards_is_refused() -> None:
    law = Rise(G)
    law.update(1.0, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="backwards"):
        law.update(0.5, np.zeros(3), np.zeros(3))


def test_attitude_rise_with_its_differentiator_by_hand() -> None:
    from quadlink.control import AttitudeRise

    law = AttitudeRise(PAPER.attitude, td_r=1.0)  # gamma 50, delta 50, Ks 10, beta 4 on roll
    eta_d = np.array([0.1, 0.0, 0.0])
    out = law.update(0.0, eta_d, np.zeros(3), np.zeros(3))
    # t = 0: x1 = eta_d, x2 = 0, e2(0) = 0 + 50 * 0.1 = 5, tau = 0
    assert np.all(out == 0.0)
    out = law.update(0.001, eta_d, np.array([0.001, 0.0, 0.0]), np.array([0.5, 0.0, 0.0]))
    # The TD is on its switching curve (x1 = target, x2 = 0): it stays. e1 = 0.099,
    # de1/dt = 0 - 0.5, e2 = -0.5 + 50 * 0.099 = 4.45; (Ks+1)(e2 - e2(0)) = 11 * -0.55 = -6.05;
    # integral = 0.001 * (11 * 50 * 4.45 + 4 tanh 4.45) = 2.45149890 -> tau = -3.59850110
    assert law.x2[0] == pytest.approx([0.0, 0.0, 0.0])
    assert out[0, 0] == pytest.approx(-3.59850110, abs=1e-7)
