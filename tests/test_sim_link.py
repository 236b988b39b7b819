"""The offline engine's link (quadlink.sim.link): nothing when there is none, the loop delays
fly's TIMESYNC measured over sitl_mock, draws that belong to a copy, and fly's prediction."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from quadlink.config.scenario import load_scenario
from quadlink.sim.batch import LinkModel, simulate_batch
from quadlink.sim.link import loop_delay, uniform
from quadlink.sim.report import metrics_document
from quadlink.sim.runner import Variation

ROOT = Path(__file__).resolve().parents[1]
FORMATION = ROOT / "configs" / "formation.yaml"


def _short(seconds: float) -> object:
    return replace(load_scenario(FORMATION), duration_s=seconds)


def test_a_link_without_delay_or_loss_changes_nothing() -> None:
    s = _short(6.0)
    vs = [Variation(), Variation(mass_scale=1.2, wind_enu_m_s=(2.0, 0.0, 0.0))]
    plain = simulate_batch(s, vs, record_hz=100.0)
    linked = simulate_batch(s, vs, record_hz=100.0, link=LinkModel())
    for a, b in zip(plain, linked, strict=True):
        assert np.array_equal(a.x, b.x) and np.array_equal(a.err, b.err)


@pytest.mark.parametrize(
    ("each_way_s", "loop_ms"),
    # fly's TIMESYNC over the embedded fleet in lockstep at 50 Hz (quadlink fly, sim.faults delay=)
    [(0.000142, 24.0), (0.0127, 36.0), (0.02, 40.0), (0.025, 68.0), (0.0, 0.0)],
)
def test_lockstep_loop_delays_are_the_ones_fly_measured(each_way_s: float, loop_ms: float) -> None:
    assert 1e3 * loop_delay(0.0, each_way_s, each_way_s, 0.004, 0.02) == pytest.approx(loop_ms, abs=1e-6)
    assert loop_delay(0.0, each_way_s, 2 * each_way_s, 0.0, 0.0) == pytest.approx(3 * each_way_s)


def test_the_draws_are_uniform_and_repeatable() -> None:
    draws = np.array([uniform(7, k, 0) for k in range(20000)])
    assert np.all((draws >= 0.0) & (draws < 1.0))
    assert abs(draws.mean() - 0.5) < 0.01 and abs(np.mean(draws < 0.2) - 0.2) < 0.01
    assert np.histogram(draws, bins=10, range=(0, 1))[0].min() > 1800
    assert [uniform(7, k, 1) for k in range(5)] == [uniform(7, k, 1) for k in range(5)]
    other = np.array([uniform(8, k, 0) for k in range(20000)])
    assert abs(np.corrcoef(draws, other)[0, 1]) < 0.03


def test_a_copy_flies_the_same_lossy_link_in_any_batch() -> None:
    s = _short(4.0)
    bad = LinkModel(0.02, 0.02, 0.01, 0.2)
    mine = Variation(mass_scale=1.1, link_seed=5)
    alone = simulate_batch(s, [mine], record_hz=100.0, link=bad)[0]
    among = simulate_batch(s, [Variation(link_seed=9), mine], record_hz=100.0, link=bad)[1]
    assert np.array_equal(alone.x, among.x)
    other_seed = simulate_batch(s, [replace(mine, link_seed=6)], record_hz=100.0, link=bad)[0]
    assert not np.array_equal(alone.x, other_seed.x)


@pytest.mark.slow
def test_fly_s_prediction_holds_the_formation_over_a_40_ms_loop() -> None:
    """As fly over sitl_mock measured it (README, quadlink sweep): 20 ms each way, the followers'
    steady error is about 11 mm with flight.prediction and about 120 mm without."""
    s = _short(20.0)
    got = {}
    for pred in (True, False):
        sc = replace(s, flight=replace(s.flight, prediction=pred))
        r = simulate_batch(sc, [Variation()], record_hz=100.0, link=LinkModel(0.02, 0.02))[0]
        doc = metrics_document(r)
        got[pred] = max(v["steady_mean_norm_m"] for v in doc["vehicles"].values() if v["role"] == "follower")
    assert got[True] < 0.02 and got[False] > 0.08, got


def test_the_response_model_is_a_first_order_lag_behind_its_dead_time() -> None:
    from quadlink.sim.response import respond, response_arrays

    h = 0.0005
    p, st = response_arrays(np.array([0.02]), np.array([0.05]), np.array([0.01]), np.array([0.0]), h)
    x = np.zeros((1, 12))
    eta_d, u_cmd = np.array([[0.2, -0.1, 0.0]]), np.array([5.0])
    roll, thrust = [], []
    respond(0, h, p, st, np.zeros((1, 3)), np.array([4.0]), x)  # at rest at 4 N before the step
    for k in range(1, 400):
        thrust.append(respond(k, h, p, st, eta_d, u_cmd, x)[0])
        roll.append(x[0, 6])
    t = h * np.arange(1, 400)
    # the step at t = h: nothing for the dead time after it, then 1 - exp(-(t - h - L) / T)
    n = np.floor((t - h - 0.02) / h + 1e-9) + 1
    want = np.where(n >= 1, 0.2 * (1.0 - np.exp(-n * h / 0.05)), 0.0)
    assert np.allclose(roll, want, atol=1e-9)
    assert x[0, 9] == pytest.approx((roll[-1] - roll[-2]) / h)
    assert thrust[int(0.01 / h) - 2] == 4.0 and thrust[int(0.01 / h)] == 5.0  # no lag: a pure delay


@pytest.mark.slow
def test_a_slower_autopilot_loop_makes_a_larger_peak() -> None:
    """The sweep's response keys act: the same formation behind PX4's measured response and
    behind one twice as slow (DESIGN.md s6), the pulse's peak grows; no torque is commanded."""
    s = replace(load_scenario(ROOT / "configs" / "formation-autopilot.yaml"), duration_s=14.0)
    fast, slow = simulate_batch(
        s,
        [
            Variation(dead_time_s=0.081, time_constant_s=0.143),
            Variation(dead_time_s=0.16, time_constant_s=0.29),
        ],
    )

    def peak(r: object) -> float:
        doc = metrics_document(r)  # type: ignore[arg-type]
        return max(v["events"][0]["peak_norm_m"] for v in doc["vehicles"].values() if v["role"] == "follower")

    assert not fast.diverged
    assert np.all(fast.tau == 0.0)
    assert peak(slow) > 1.2 * peak(fast) or slow.diverged
