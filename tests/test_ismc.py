"""ISMC formation law, Eq. (56), (59), (60), and the PD baseline."""

import numpy as np
import pytest

from quadlink.control.gains import PAPER
from quadlink.control.ismc import Ismc
from quadlink.control.pd import pd_step


def test_ismc_by_hand() -> None:
    law = Ismc(PAPER.formation)  # mu 26, k 10, c 4, eps 1 on x
    e = np.array([0.1, 0.0, 0.0])
    e_dot = np.array([0.2, 0.0, 0.0])
    u0 = law.update(0.0, e, e_dot)
    # s = 0.2 + 26*0.1 = 2.8; u = 26*0.2 + 10*2.8 + 5 tanh(2.8) + P(=0)
    assert u0[0, 0] == pytest.approx(5.2 + 28.0 + 5.0 * np.tanh(2.8))
    u1 = law.update(0.01, e, e_dot)
    # dP/dt = s (Eq. 59): P = 0.028 after 0.01 s
    assert law.p_hat[0, 0] == pytest.approx(0.028)
    assert u1[0, 0] == pytest.approx(u0[0, 0] + 0.028)


def test_adaptive_term_learns_a_constant_disturbance() -> None:
    """On the double integrator (Eq. 52) with a constant push, P converges to cancel it.

    Near s = 0, s' = -(k + c + eps) s - (P + push) and P' = s: the slow root of
    l^2 + (k + c + eps) l + 1 is about -1/15 on x, a 15 s time constant; after 100 s about
    e^-6.7 = 0.13 % of the push is left."""
    law = Ismc(PAPER.formation)
    pos = np.zeros(3)
    vel = np.zeros(3)
    push = np.array([1.0, -2.0, 0.5])
    dt = 1e-3
    for k in range(100000):
        u = law.update(k * dt, -pos, -vel)[0]
        vel += dt * (u + push)
        pos += dt * vel
    assert law.p_hat[0] == pytest.approx(-push, abs=5e-3)
    assert np.abs(pos).max() < 1e-4


def test_pd_by_hand() -> None:
    out = pd_step(
        np.array([[1.0, 2.0, 3.0]]), np.array([[0.5, 0.5, 0.5]]), PAPER.pd_position.kp, PAPER.pd_position.kd
    )
    assert out[0] == pytest.approx([14 + 2.5, 28 + 2.5, 24 + 1.5])


def test_formation_error_turns_with_the_leader() -> None:
    from quadlink.control.follower import accel_to_thrust_vector, formation_error

    # Leader at (1, 2, 3) moving east at 0.5 m/s, facing north (yaw pi/2) and turning at
    # 0.2 rad/s; the slot is 2 m ahead of it, drifting left at 0.1 m/s; the follower sits
    # at the origin. Ahead is north: d_w = (0, 2, 0); its rate R (0, 0.1, 0) = (-0.1, 0, 0)
    # plus the turn 0.2 x (-2, 0, 0): (-0.5, 0, 0), cancelling the leader's 0.5 m/s.
    e, e_dot = formation_error(
        np.array([[1.0, 2.0, 3.0]]),
        np.array([[0.5, 0.0, 0.0]]),
        np.array([np.pi / 2]),
        np.array([0.2]),
        np.array([[2.0, 0.0, 0.0]]),
        np.array([[0.0, 0.1, 0.0]]),
        np.zeros((1, 3)),
        np.zeros((1, 3)),
    )
    assert e[0] == pytest.approx([1.0, 4.0, 3.0])
    assert e_dot[0] == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
    v = accel_to_thrust_vector(np.array([[1.0, 0.0, 0.0]]), np.array([6.5]))
    assert v[0] == pytest.approx(np.array([1.0, 0.0, 9.81]) * 6.5 / 9.81)
