"""The paper's claims (Sections 4-5), measured on full 100 s runs of configs/paper.yaml.

Every bound on a figure of the README's table ("What the paper's scenario gives") holds that
figure within a factor of two, the project's rule (``_near``): an upper bound at most twice the
figure, a lower bound at least half of it, tighter where the test held it closer before. Each
run takes one to two seconds once the kernels are compiled; they are run once per module, and
the tests that run the full scenario are marked ``slow``.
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
MM = 1e-3


@cache
def run(controller: str = "rise", disturbance: str = "nominal", followers: str = "point-mass") -> dict:
    s = load_scenario(PAPER, controller=controller, disturbance=disturbance, followers=followers)
    return metrics_document(simulate(s))


def _event(v: dict, t: float) -> dict:
    return next(e for e in v["events"] if e["t_s"] == t)


def _followers(m: dict) -> list[dict]:
    return [v for v in m["vehicles"].values() if v["role"] == "follower"]


def _near(
    value: float | None, figure: float, what: str, *, lo: float | None = None, hi: float | None = None
) -> None:
    """The README's figure holds: value within a factor of two of it, or within lo..hi, a
    tighter band (never a wider one)."""
    lo = figure / 2 if lo is None else lo
    hi = 2 * figure if hi is None else hi
    assert figure / 2 <= lo <= hi <= 2 * figure, (what, lo, hi)  # the band itself keeps the rule
    assert value is not None and lo <= value <= hi, (
        f"{what}: {value}, the README says {figure:g} ({lo:g}..{hi:g})"
    )


@pytest.mark.slow
def test_rise_leader_nominal() -> None:
    m = run()
    assert not m["diverged"]
    lead = m["vehicles"]["leader"]
    for axis, figure in enumerate((0.022 * MM, 0.019 * MM, 0.001 * MM)):
        _near(lead["steady_mean_abs_m"][axis], figure, f"steady error, axis {axis}")
    step = _event(lead, 50.0)
    _near(step["peak_abs_m"][0], 99 * MM, "step peak x", lo=60 * MM, hi=150 * MM)
    _near(step["peak_abs_m"][1], 99 * MM, "step peak y", lo=60 * MM, hi=150 * MM)
    _near(step["peak_abs_m"][2], 36 * MM, "step peak z", hi=70 * MM)
    _near(step["settle_s"], 2.9, "step settling [s]", hi=5.0)
    assert max(lead["att_steady_mean_abs_rad"]) < 0.05  # no figure in the README


@pytest.mark.slow
def test_ismc_followers_nominal() -> None:
    m = run()
    assert len(_followers(m)) == 6
    for v in _followers(m):
        for t in (10.0, 60.0):
            e = _event(v, t)
            _near(e["peak_norm_m"], 51 * MM, f"pulse peak at {t:g} s", hi=0.1)
            _near(e["settle_s"], 0.37, f"pulse settling at {t:g} s")
        assert v["steady_mean_norm_m"] <= 2e-3  # no figure in the README


@pytest.mark.slow
def test_increased_disturbance_eq68() -> None:
    nominal = _event(run()["vehicles"]["leader"], 50.0)
    m = run(disturbance="increased")
    assert not m["diverged"]
    lead = m["vehicles"]["leader"]
    for axis, figure in enumerate((0.04 * MM, 0.03 * MM, 0.002 * MM)):
        _near(lead["steady_mean_abs_m"][axis], figure, f"steady error, axis {axis}")
    step = _event(lead, 50.0)
    for axis in (0, 1, 2):  # 150, 149, 54 mm: x1.5 the nominal step's
        ratio = step["peak_abs_m"][axis] / nominal["peak_abs_m"][axis]
        _near(ratio, 1.5, f"step peak against Eq. (67)'s, axis {axis}", lo=1.3, hi=1.7)
    _near(step["settle_s"], 3.2, "step settling [s]", hi=6.0)
    for v in _followers(m):
        for t in (10.0, 60.0):
            e = _event(v, t)
            _near(e["peak_norm_m"], 62 * MM, f"pulse peak at {t:g} s", hi=0.12)
            _near(e["settle_s"], 0.38, f"pulse settling at {t:g} s")


@pytest.mark.slow
def test_pd_baseline_is_worse() -> None:
    rise, pd = run(), run(controller="pd")
    lead = pd["vehicles"]["leader"]
    assert pd["diverged"] and pd["diverged_at_s"] == pytest.approx(63.6, abs=0.1), pd["diverged_at_s"]
    step = _event(lead, 50.0)
    # the README's z (30.7 m) is the peak up to 60 s; the event's window closes 3 pulse widths
    # before the 60 s pulse, where it is 24.5 m
    for axis, figure in enumerate((1.2, 2.7, 30.7)):
        _near(step["peak_abs_m"][axis], figure, f"PD step peak, axis {axis} [m]")
    for name, v in pd["vehicles"].items():
        if v["role"] == "follower":
            ismc = _event(rise["vehicles"][name], 10.0)["peak_norm_m"]
            peak = _event(v, 10.0)["peak_norm_m"]
            _near(peak, 583 * MM, f"{name}: PD pulse peak")
            assert peak >= 11.0 * ismc, (name, peak / ismc)  # the README: 11 times the ISMC's


@pytest.mark.slow
def test_quadrotor_followers_within_a_factor_two() -> None:
    """Quadrotor followers against the paper's point-mass ones (the README's table: the leader
    as above, the followers' pulse peak 63 mm against 51 mm, settling 0.32 s against 0.37 s)."""
    m, point = run(followers="quadrotor"), run()
    assert not m["diverged"]
    # the leader does not see its followers: its run is the point-mass run's, to the bit
    assert m["vehicles"]["leader"] == point["vehicles"]["leader"]
    assert len(_followers(m)) == 6
    for name, v in m["vehicles"].items():
        if v["role"] != "follower":
            continue
        w = point["vehicles"][name]
        for t in (10.0, 60.0):
            e, f = _event(v, t), _event(w, t)
            _near(e["peak_norm_m"], 63 * MM, f"{name}: pulse peak at {t:g} s")
            _near(e["settle_s"], 0.32, f"{name}: pulse settling at {t:g} s")
            _near(e["peak_norm_m"] / f["peak_norm_m"], 1.0, f"{name}: pulse peak against point-mass's")
            _near(e["settle_s"] / f["settle_s"], 1.0, f"{name}: settling against point-mass's")
        _near(v["steady_mean_norm_m"] / w["steady_mean_norm_m"], 1.0, f"{name}: steady against point-mass's")


def test_runs_are_deterministic() -> None:
    s = replace(load_scenario(PAPER), duration_s=12.0)
    a, b = simulate(s), simulate(s)
    assert np.array_equal(a.x, b.x)


@pytest.mark.slow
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


@pytest.mark.slow
def test_wind_mass_error_and_horizontal_gust() -> None:
    """Scenario options act: a 30 % heavier fleet in a 2 m/s wind still holds the paper's
    steady state; a gust confined to x and y leaves the followers' z untouched."""
    base = load_scenario(PAPER)
    d = replace(base.disturbances, mass_scale=1.3, wind_enu_m_s=(2.0, -1.0, 0.0), pulse_axes=(1.0, 1.0, 0.0))
    m = metrics_document(simulate(replace(base, disturbances=d)))
    assert not m["diverged"]
    # the paper's steady state: at most twice the README's 0.022, 0.019, 0.001 mm
    steady = m["vehicles"]["leader"]["steady_mean_abs_m"]
    assert all(e <= 2 * f for e, f in zip(steady, (0.022 * MM, 0.019 * MM, 0.001 * MM), strict=True)), steady
    for v in _followers(m):
        e = _event(v, 10.0)
        assert e["peak_abs_m"][2] < 0.1 * e["peak_abs_m"][0]
        assert 0.01 <= e["peak_norm_m"] <= 0.1


@pytest.mark.slow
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
