"""The gain rule (quadlink.control.gain_rule): margins computed right, the paper's gains
predicted to fail on real autopilots' attitude response, and the derived ones meeting it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadlink.control.follower import FollowerIsmc
from quadlink.control.gain_rule import (
    DEFAULT_RESPONSES,
    GAIN_ERRORS,
    GAIN_MARGIN,
    PHASE_MARGIN_DEG,
    ROBUST_PHASE_MARGIN_DEG,
    Pid,
    ResponseModel,
    assess,
    derive,
    derived_ismc,
    ismc_pid,
    loop_margins,
    rise_pid,
    slowed_ismc,
    slowed_rise,
)
from quadlink.control.gains import PAPER
from quadlink.control.ismc import IsmcGains
from quadlink.control.leader import Limits

MASS = 0.65
PERIOD = 0.02


def test_margins_of_an_integrator_behind_a_delay_are_the_textbook_ones() -> None:
    """Kd only and no lag: L(s) = k e^{-Ls} / s, crossover k, phase margin 90 deg - k L."""
    k, dead = 4.0, 0.1
    m = loop_margins(Pid(k, 0.0, 0.0), ResponseModel(dead, 0.0), 0.0)
    assert m.crossover_rad_s == pytest.approx(k, rel=2e-3)
    assert m.phase_margin_deg == pytest.approx(90.0 - math.degrees(k * dead), abs=0.3)
    # the phase reaches -180 deg where w L = pi / 2: the gain margin is 1 / |L| there
    w180 = math.pi / 2 / dead
    assert m.gain_margin == pytest.approx(w180 / k, rel=5e-3)
    assert m.delay_margin_s == pytest.approx(math.radians(m.phase_margin_deg) / k, rel=5e-3)


def test_a_lag_costs_its_phase_at_the_crossover() -> None:
    k, tau = 3.0, 0.2
    m = loop_margins(Pid(k, 0.0, 0.0), ResponseModel(0.0, tau), 0.0)
    # |L| = k / (w sqrt(1 + (w tau)^2)) = 1
    wc = math.sqrt((-1 + math.sqrt(1 + 4 * (k * tau) ** 2)) / (2 * tau**2))
    assert m.crossover_rad_s == pytest.approx(wc, rel=2e-3)
    assert m.phase_margin_deg == pytest.approx(90.0 - math.degrees(math.atan(wc * tau)), abs=0.3)


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_the_papers_gains_have_no_margin_on_a_real_autopilot(autopilot: str) -> None:
    """What was seen on real SITL (DESIGN.md s6): the followers limit-cycle at the tilt limit.
    The linearised loops say so too: negative phase margins."""
    r = DEFAULT_RESPONSES[autopilot]
    follower = assess(PAPER, r, 0.02, PERIOD, MASS, "follower")
    leader = assess(PAPER, r, 0.02, PERIOD, MASS, "leader")
    assert all(m.phase_margin_deg < 0 for m in follower[:2])
    assert all(m.phase_margin_deg < 0 for m in leader[:2])


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4", "companion"])
@pytest.mark.parametrize("delay", [0.0, 0.03])
def test_derived_gains_meet_the_rule(autopilot: str, delay: float) -> None:
    r = DEFAULT_RESPONSES[autopilot]
    d = derive(PAPER, r, delay, PERIOD, MASS)
    total = delay + 0.5 * PERIOD
    for j in range(3):
        for pid in (rise_pid(d.gains.position, j, MASS), ismc_pid(d.gains.formation, j)):
            m = loop_margins(pid, r.axis(j), total)
            assert m.phase_margin_deg >= PHASE_MARGIN_DEG and m.gain_margin >= GAIN_MARGIN
            for g in GAIN_ERRORS:
                assert loop_margins(pid, r.axis(j), total, g).phase_margin_deg >= ROBUST_PHASE_MARGIN_DEG
    # and they are the smallest slow-down that does: 5 % less fails somewhere
    faster = derived_ismc(PAPER.formation, d.kappa_formation / 1.05)
    ok = [
        loop_margins(ismc_pid(faster, j), r.axis(j), total).phase_margin_deg >= PHASE_MARGIN_DEG
        for j in range(3)
        if d.kappa_formation[j] > 1.05
    ]
    assert not all(ok) or not ok


def test_a_slower_attitude_loop_asks_for_a_slower_outer_loop() -> None:
    fast = derive(PAPER, DEFAULT_RESPONSES["companion"], 0.0, PERIOD, MASS)
    slow = derive(PAPER, DEFAULT_RESPONSES["px4"], 0.0, PERIOD, MASS)
    assert np.all(slow.kappa_formation[:2] > 2.5 * fast.kappa_formation[:2])
    assert np.all(slow.kappa_position[:2] > 2.5 * fast.kappa_position[:2])


@pytest.mark.parametrize("kappa", [2.0, 7.5])
def test_time_scaling_keeps_the_closed_loop_shape(kappa: float) -> None:
    """With an ideal inner loop the slowed law's closed loop (s^3 + Kd s^2 + Kp s + Ki) has the
    paper's poles divided by kappa, for both laws and every axis."""
    k = np.full(3, kappa)
    for j in range(3):
        for before, after in (
            (ismc_pid(PAPER.formation, j), ismc_pid(slowed_ismc(PAPER.formation, k), j)),
            (rise_pid(PAPER.position, j, MASS), rise_pid(slowed_rise(PAPER.position, k), j, MASS)),
        ):
            p0 = np.sort_complex(np.roots([1.0, before.kd, before.kp, before.ki]))
            p1 = np.sort_complex(np.roots([1.0, after.kd, after.kp, after.ki]))
            assert np.allclose(p1, p0 / kappa, rtol=1e-9, atol=1e-12)


def test_the_adaptive_rate_of_one_is_the_papers_law_bit_for_bit() -> None:
    lim = Limits(math.radians(45.0), 0.6, 13.0)
    hover = np.array([6.4])
    explicit = IsmcGains(PAPER.formation.mu, PAPER.formation.k, PAPER.formation.c, PAPER.formation.eps)
    a, b = FollowerIsmc(PAPER.formation, lim, hover), FollowerIsmc(explicit, lim, hover)
    rng = np.random.default_rng(3)
    for i in range(50):
        e, ed = rng.normal(size=(1, 3)), rng.normal(size=(1, 3))
        out_a = a.update(0.02 * i, e, ed, np.zeros(1))
        out_b = b.update(0.02 * i, e, ed, np.zeros(1))
        for x, y in zip(out_a, out_b, strict=True):
            assert np.array_equal(x, y)
    # and another rate integrates the adaptive term at that rate
    half = FollowerIsmc(
        IsmcGains(explicit.mu, explicit.k, explicit.c, explicit.eps, np.full(3, 0.5)), lim, hover
    )
    ref = FollowerIsmc(explicit, lim, hover)
    e, ed = np.array([[0.1, -0.2, 0.05]]), np.zeros((1, 3))
    for i in range(3):
        half.update(0.02 * i, e, ed, np.zeros(1))
        ref.update(0.02 * i, e, ed, np.zeros(1))
    assert np.allclose(half.p_hat, 0.5 * ref.p_hat)


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_the_derived_ismc_keeps_the_papers_integral_time(autopilot: str) -> None:
    """Slowed by kappa^2 with the rest, the adaptive term would take an hour to cancel a steady
    load at kappa ~ 17; the derived law keeps the paper's Kp / Ki (about 15 s) on every axis."""
    d = derive(PAPER, DEFAULT_RESPONSES[autopilot], 0.02, PERIOD, MASS)
    assert np.all(d.kappa_formation > 4.0)
    for j in range(3):
        paper, derived = ismc_pid(PAPER.formation, j), ismc_pid(d.gains.formation, j)
        plain = ismc_pid(slowed_ismc(PAPER.formation, d.kappa_formation), j)
        assert derived.kp / derived.ki == pytest.approx(paper.kp / paper.ki, rel=1e-9)
        assert plain.kp / plain.ki > 4.0 * paper.kp / paper.ki  # what plain slowing would give
