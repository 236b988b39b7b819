"""The paper's claims (Sections 4-5), measured on full 100 s runs of configs/paper.yaml.

Each run takes one to two seconds once the kernels are compiled; they are run once per module.
"""

from dataclasses import replace
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from quadlink.config.scenario import load_scenario
from quadlink.sim import simulate
from quadlink.sim.report import metrics_document

PAPER = Path(__file__).resolve().parents[1] / "configs" / "paper.yaml"


@cache
def run(controller: str = "rise", disturbance: str = "nominal", followers: str = "point-mass") -> dict:
    s = load_scenario(PAPER, controller=controller, disturbance=disturbance, followers=followers)
    return metrics_document(simulate(s))


def _event(v: dict, t: float) -> dict:
    return next(e for e in v["events"] if e["t_s"] == t)


def _followers(m: dict) -> list[dict]:
    return [v for v in m["vehicles"].values() if v["role"] == "follower"]


def test_rise_leader_nominal() -> None:
    m = run()
    assert not m["diverged"]
    lead = m["vehicles"]["leader"]
    assert max(lead["steady_mean_abs_m"]) <= 1e-3
    step = _event(lead, 50.0)
    assert 0.06 <= step["peak_abs_m"][0] <= 0.15
    assert 0.06 <= step["peak_abs_m"][1] <= 0.15
    assert 0.015 <= step["peak_abs_m"][2] <= 0.07
    assert step["settle_s"] is not None and step["settle_s"] <= 5.0
    assert max(lead["att_steady_mean_abs_rad"]) < 0.05


def test_ismc_followers_nominal() -> None:
    m = run()
    assert len(_followers(m)) == 6
    for v in _followers(m):
        for t in (10.0, 60.0):
            e = _event(v, t)
            assert 0.01 <= e["peak_norm_m"] <= 0.1
            assert e["settle_s"] is not None and e["settle_s"] <= 2.0
        assert v["steady_mean_norm_m"] <= 2e-3


def test_increased_disturbance_eq68() -> None:
    nominal = _event(run()["vehicles"]["leader"], 50.0)
    m = run(disturbance="increased")
    assert not m["diverged"]
    step = _event(m["vehicles"]["leader"], 50.0)
    for axis in (0, 1):
        assert 1.3 <= step["peak_abs_m"][axis] / nominal["peak_abs_m"][axis] <= 1.7
    assert step["settle_s"] is not None and step["settle_s"] <= 6.0
    for v in _followers(m):
        for t in (10.0, 60.0):
            e = _event(v, t)
            assert e["peak_norm_m"] < 0.12
            assert e["settle_s"] is not None and e["settle_s"] <= 2.0


def test_pd_baseline_is_worse() -> None:
    rise, pd = run(), run(controller="pd")
    lead = pd["vehicles"]["leader"]
    diverged_after_step = pd["diverged"] and pd["diverged_at_s"] > 50.0
    steady_ratio = max(lead["steady_mean_abs_m"]) / max(rise["vehicles"]["leader"]["steady_mean_abs_m"])
    assert diverged_after_step or steady_ratio >= 100.0
    for name, v in pd["vehicles"].items():
        if v["role"] == "follower":
            ismc = _event(rise["vehicles"][name], 10.0)["peak_norm_m"]
            assert _event(v, 10.0)["peak_norm_m"] >= 5.0 * ismc


def test_quadrotor_followers_within_a_factor_two() -> None:
    m = run(followers="quadrotor")
    assert not m["diverged"]
    for v in _followers(m):
        for t in (10.0, 60.0):
            e = _event(v, t)
            assert 0.005 <= e["peak_norm_m"] <= 0.2
            assert e["settle_s"] is not None and e["settle_s"] <= 4.0
        assert v["steady_mean_norm_m"] <= 4e-3


def test_runs_are_deterministic() -> None:
    s = replace(load_scenario(PAPER), duration_s=12.0)
    a, b = simulate(s), simulate(s)
    assert np.array_equal(a.x, b.x)


def test_divergence_is_reported_with_what_was_recorded() -> None:
    m = run(controller="pd")
    assert m["diverged"] is True
    assert "leader diverged at t =" in m["diverged_reason"]
    assert m["duration_s"] == pytest.approx(m["diverged_at_s"], abs=0.01)


def test_sampled_attitude_rise_needs_2khz_for_a_lighter_vehicle() -> None:
    """DESIGN.md s6, measured: 30 % lighter (inertia x0.7) diverges at 1 kHz, flies at 2 kHz,
    and the pre-flight ratio check says so before the run."""
    from quadlink.config.scenario import Rates
    from quadlink.sim.runner import attitude_rate_warnings

    base = load_scenario(PAPER, followers="quadrotor")
    light = replace(
        base, duration_s=20.0, disturbances=replace(base.disturbances, mass_scale=0.7, inertia_scale=0.7)
    )
    assert attitude_rate_warnings(base) == []
    assert any("roll at 1000 Hz" in w for w in attitude_rate_warnings(light))
    assert simulate(light).diverged
    fast = replace(light, rates=Rates(1000.0, 2000.0, 2000.0))
    assert attitude_rate_warnings(fast) == []
    assert not simulate(fast).diverged


def test_wind_mass_error_and_horizontal_gust() -> None:
    """Scenario options act: a 30 % heavier fleet in a 2 m/s wind still holds the paper's
    steady state; a gust confined to x and y leaves the followers' z untouched."""
    base = load_scenario(PAPER)
    d = replace(base.disturbances, mass_scale=1.3, wind_enu_m_s=(2.0, -1.0, 0.0), pulse_axes=(1.0, 1.0, 0.0))
    m = metrics_document(simulate(replace(base, disturbances=d)))
    assert not m["diverged"]
    assert max(m["vehicles"]["leader"]["steady_mean_abs_m"]) <= 1e-3
    for v in _followers(m):
        e = _event(v, 10.0)
        assert e["peak_abs_m"][2] < 0.1 * e["peak_abs_m"][0]
        assert 0.01 <= e["peak_norm_m"] <= 0.1


def test_tilt_limited_flight_config_rides_a_horizontal_gust() -> None:
    """The flight-config shape of DESIGN.md s6: 45-degree tilt, thrust within [0.1, 2] m g,
    the pulse as a horizontal gust, outer loops at 50 Hz, quadrotor followers. The limits are
    hit, the anti-windup keeps the settling short, and no vehicle tilts past the limit."""
    from quadlink.config.scenario import LimitsConfig, Rates

    base = load_scenario(PAPER, followers="quadrotor")
    s = replace(
        base,
        duration_s=70.0,
        rates=Rates(50.0, 1000.0, 1000.0),
        limits=LimitsConfig(np.radians(45.0), 0.1, 2.0),
        disturbances=replace(base.disturbances, pulse_axes=(1.0, 1.0, 0.0)),
    )
    m = metrics_document(simulate(s))
    assert not m["diverged"]
    lead = m["vehicles"]["leader"]
    assert _event(lead, 50.0)["peak_norm_m"] <= 0.2
    for v in _followers(m):
        e = _event(v, 10.0)
        assert e["peak_norm_m"] <= 0.2
        assert e["settle_s"] is not None and e["settle_s"] <= 3.0
        assert v["limit_active_s"]["tilt"] > 0.0
        assert v["max_tilt_rad"] <= np.radians(45.0) + 0.1
