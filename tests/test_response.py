"""quadlink.control.response: step figures and the FOPDT fit against analytic responses,
sampled at 100 Hz with jitter (and a sample or two missing), as ATTITUDE arrives."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadlink.control.response import (
    StepMetrics,
    fit_fopdt,
    fopdt_from_step_metrics,
    fopdt_response,
    measure_step,
    summarize,
)

STEP = math.radians(10.0)
T_STEP = 1.0


def _times(seed: int, t_end: float = 2.5, jitter_s: float = 0.002, drop: tuple[int, ...] = ()) -> np.ndarray:
    """100 Hz sample times with uniform jitter, some samples missing."""
    rng = np.random.default_rng(seed)
    k = np.arange(int(t_end / 0.01))
    t = k * 0.01 + rng.uniform(-jitter_s, jitter_s, k.size)
    return np.delete(t, list(drop))


def _fopdt(t: np.ndarray, dead: float, tau: float, t_step: float = T_STEP) -> np.ndarray:
    s = np.clip(t - t_step - dead, 0.0, None)
    return STEP * (1.0 - np.exp(-s / tau))


def _second_order(t: np.ndarray, dead: float, zeta: float, wn: float, t_step: float = T_STEP) -> np.ndarray:
    s = np.clip(t - t_step - dead, 0.0, None)
    wd = wn * math.sqrt(1.0 - zeta * zeta)
    return STEP * (
        1.0 - np.exp(-zeta * wn * s) * (np.cos(wd * s) + zeta / math.sqrt(1.0 - zeta * zeta) * np.sin(wd * s))
    )


def _dense_figures(f: object) -> tuple[float, float, float, float]:
    """(dead, rise, overshoot, settle) of a response function by a 1 us grid."""
    t = np.arange(T_STEP, T_STEP + 1.5, 1e-6)
    r = f(t) / STEP  # type: ignore[operator]

    def first(level: float) -> float:
        return float(t[np.argmax(r >= level)] - T_STEP)

    outside = np.flatnonzero(np.abs(r - 1.0) > 0.1)
    return first(0.05), first(0.9) - first(0.1), float(r.max() - 1.0), float(t[outside[-1]] - T_STEP)


@pytest.mark.parametrize("seed", range(6))
def test_a_first_order_lag_behind_a_dead_time(seed: int) -> None:
    """The real autopilots' shape (DESIGN.md s6): tau 0.14 s behind 65 ms."""
    dead, tau = 0.065, 0.14
    t = _times(seed)
    m = measure_step(t, _fopdt(t, dead, tau), T_STEP, 0.0, STEP)
    assert m is not None and m.valid
    assert m.step_rad == pytest.approx(STEP)
    assert m.dead_time_s == pytest.approx(dead + tau * math.log(1 / 0.95), abs=1.5e-3)
    assert m.rise_s == pytest.approx(tau * math.log(9.0), abs=2e-3)
    assert m.overshoot_frac == 0.0
    assert m.settle_10_s == pytest.approx(dead + tau * math.log(10.0), abs=1.5e-3)
    back_dead, back_tau = fopdt_from_step_metrics(m)
    assert back_dead == pytest.approx(dead, abs=2e-3) and back_tau == pytest.approx(tau, rel=0.02)


@pytest.mark.parametrize("seed", range(6))
def test_a_second_order_response_with_16_percent_overshoot(seed: int) -> None:
    """sitl_mock's companion RISE today: fast, 16 % overshoot, 20-32 ms of dead time."""
    dead, zeta, wn = 0.02, 0.504, 38.0

    def f(t: np.ndarray) -> np.ndarray:
        return _second_order(t, dead, zeta, wn)

    ref_dead, ref_rise, ref_over, ref_settle = _dense_figures(f)
    assert ref_over == pytest.approx(math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), abs=1e-5)
    assert 0.155 < ref_over < 0.165 and 0.03 < ref_rise < 0.06
    t = _times(seed)
    m = measure_step(t, f(t), T_STEP, 0.0, STEP)
    assert m is not None and m.valid
    assert m.dead_time_s == pytest.approx(ref_dead, abs=2e-3)
    assert m.rise_s == pytest.approx(ref_rise, abs=2e-3)
    assert m.overshoot_frac == pytest.approx(ref_over, abs=0.01)  # a peak between samples
    assert m.settle_10_s == pytest.approx(ref_settle, abs=2e-3)


def test_samples_missing_at_the_crossings_and_a_step_down() -> None:
    """Lost samples cost only the resolution of the hole they leave."""
    dead, tau = 0.065, 0.14
    t5, t10, t90 = (T_STEP + dead + tau * math.log(1 / (1 - x)) for x in (0.05, 0.1, 0.9))
    t = _times(3)
    lost = [
        *np.argsort(np.abs(t - t10))[:1],
        *np.argsort(np.abs(t - t90))[:2],
        *np.argsort(np.abs(t - 1.2))[:2],
    ]
    t1 = np.delete(t, lost)
    m = measure_step(t1, STEP - _fopdt(t1, dead, tau), T_STEP, STEP, 0.0)  # from STEP down to 0
    assert m is not None and m.valid and m.step_rad == pytest.approx(-STEP)
    assert m.dead_time_s == pytest.approx(t5 - T_STEP, abs=1.5e-3)
    assert m.rise_s == pytest.approx(t90 - t10, abs=3e-3)
    assert m.settle_10_s == pytest.approx(t90 - T_STEP, abs=3e-3)
    # two lost where the response bends hardest (the 5 % and 10 % of a fast second-order
    # response, 9 and 12 ms after it starts): those crossings are still placed inside the hole
    zeta, wn = 0.504, 38.0
    ref_dead, _, ref_over, ref_settle = _dense_figures(lambda x: _second_order(x, 0.02, zeta, wn))
    t2 = np.delete(t, np.argsort(np.abs(t - T_STEP - ref_dead))[:2])
    m = measure_step(t2, _second_order(t2, 0.02, zeta, wn), T_STEP, 0.0, STEP)
    assert m is not None and m.valid
    assert m.dead_time_s == pytest.approx(ref_dead, abs=0.015)
    assert m.t90_s - m.rise_s == pytest.approx(ref_dead + 0.003, abs=0.015)
    assert m.overshoot_frac == pytest.approx(ref_over, abs=0.01)
    assert m.settle_10_s == pytest.approx(ref_settle, abs=2e-3)


def test_a_hole_wider_than_a_few_samples_is_not_interpolated_across() -> None:
    t = _times(1, jitter_s=0.0)
    t = t[(t < 1.05) | (t > 1.2)]  # 15 samples lost over the 5 % and 10 % crossings
    m = measure_step(t, _fopdt(t, 0.07, 0.14), T_STEP, 0.0, STEP)
    assert m is not None
    assert math.isnan(m.dead_time_s) and math.isnan(m.t10_s) and math.isnan(m.rise_s)
    assert math.isfinite(m.t90_s) and math.isfinite(m.settle_10_s)


def test_one_noise_spike_does_not_end_the_dead_time() -> None:
    t = _times(2, jitter_s=0.0)
    y = _fopdt(t, 0.07, 0.14)
    y[np.argmax(t > T_STEP + 0.02)] = 0.5 * STEP  # one bad sample 20 ms after the step
    m = measure_step(t, y, T_STEP, 0.0, STEP)
    assert m is not None
    assert m.dead_time_s == pytest.approx(0.07 + 0.14 * math.log(1 / 0.95), abs=1.5e-3)


def test_too_short_too_noisy_or_unsettled_records() -> None:
    t = _times(4)
    y = _fopdt(t, 0.07, 0.14)
    assert measure_step(t[t < 1.03], y[t < 1.03], T_STEP, 0.0, STEP) is None  # 2 samples after
    assert measure_step(t[t > 1.0], y[t > 1.0], T_STEP, 0.0, STEP) is None  # nothing before
    short = measure_step(t, y, T_STEP, 0.0, STEP, t_end_s=1.3)  # ends before 90 %
    assert short is not None and math.isfinite(short.dead_time_s)
    assert math.isnan(short.t90_s) and math.isnan(short.overshoot_frac) and math.isnan(short.settle_10_s)
    assert not short.valid
    noisy = y + np.random.default_rng(0).normal(0.0, 0.2 * STEP, y.size)
    assert measure_step(t, noisy, T_STEP, 0.0, STEP) is None
    with pytest.raises(ValueError, match="two different"):
        measure_step(t, y, T_STEP, 0.1, 0.1)
    with pytest.raises(ValueError, match="1-D arrays of one length"):
        measure_step(t, y[:-1], T_STEP, 0.0, STEP)


def test_a_little_noise_keeps_the_figures_and_more_drops_the_dead_time() -> None:
    t = _times(5)
    y = _fopdt(t, 0.07, 0.14)
    rng = np.random.default_rng(1)
    m = measure_step(t, y + rng.normal(0.0, 0.002 * STEP, y.size), T_STEP, 0.0, STEP)
    assert m is not None and m.valid and m.noise_frac < 0.005
    assert m.dead_time_s == pytest.approx(0.07 + 0.14 * math.log(1 / 0.95), abs=3e-3)
    m = measure_step(t, y + rng.normal(0.0, 0.04 * STEP, y.size), T_STEP, 0.0, STEP)
    assert m is not None and math.isnan(m.dead_time_s) and 0.02 < m.noise_frac < 0.1


def _doublets(amp: float, hold: float, cycles: int, t0: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """The command timeline of characterize: 0 -> +A -> 0 -> -A -> 0, each held ``hold``."""
    levels = [amp, 0.0, -amp, 0.0] * cycles
    return np.concatenate([[0.0], t0 + hold * np.arange(len(levels))]), np.array([0.0, *levels])


def test_fit_fopdt_recovers_the_model_from_doublets_with_noise() -> None:
    dead, tau, gain = 0.075, 0.14, 0.97
    t_u, u = _doublets(STEP, 1.0, 2)
    t = _times(7, t_end=9.0)
    y = fopdt_response(t, t_u, u, dead, tau, gain) + np.random.default_rng(2).normal(0.0, 2e-4, t.size)
    fit = fit_fopdt(t, u, y, t_u_s=t_u)
    assert fit.dead_time_s == pytest.approx(dead, abs=1e-3)
    assert fit.time_constant_s == pytest.approx(tau, rel=0.01)
    assert fit.gain == pytest.approx(gain, rel=0.005)
    assert fit.rms == pytest.approx(2e-4, rel=0.2)
    # the command sampled at the samples (held from the first sample that shows it) starts
    # each step up to a sample late: the dead time comes out up to one interval short
    u_at_t = u[np.searchsorted(t_u, t, side="right") - 1]
    dead_s, tau_s, gain_s, _ = fit_fopdt(t, u_at_t, y)
    assert dead - 0.012 < dead_s <= dead + 1e-3
    assert tau_s == pytest.approx(tau, rel=0.05) and gain_s == pytest.approx(gain, rel=0.01)


def test_fit_fopdt_of_an_exact_first_order_lag_and_a_trim_offset() -> None:
    t = np.arange(0.0, 4.0, 0.01)
    t_u, u = np.array([0.0, 1.0, 2.5]), np.array([0.0, 0.2, -0.1])
    y = fopdt_response(t, t_u, u, 0.05, 0.3, 1.0) + 0.01  # a trim the fit absorbs
    fit = fit_fopdt(t, u, y, t_u_s=t_u)
    assert fit.dead_time_s == pytest.approx(0.05, abs=1e-4)
    assert fit.time_constant_s == pytest.approx(0.3, rel=1e-3)
    assert fit.gain == pytest.approx(1.0, rel=1e-3) and fit.rms < 1e-5
    with pytest.raises(ValueError, match="never changes"):
        fit_fopdt(t, np.zeros_like(t), y)


def test_the_lag_is_exact_over_long_records_and_tiny_time_constants() -> None:
    """The closed-form recurrence works in blocks: no overflow however long the record."""
    t = np.arange(0.0, 120.0, 0.01)
    t_u, u = np.array([0.0, 60.0, 119.0]), np.array([1.0, -1.0, 1.0])
    for tau in (1e-3, 0.05, 3.0):
        y = fopdt_response(t, t_u, u, 0.0, tau, 1.0)
        assert np.all(np.isfinite(y))
        s = t[(t > 60.0) & (t < 119.0)] - 60.0
        expect = -1.0 + 2.0 * np.exp(-s / tau)
        assert np.allclose(y[(t > 60.0) & (t < 119.0)], expect, atol=1e-9)


def test_summarize_gives_min_max_ranges_in_the_tables_units() -> None:
    def m(dead: float, rise: float, over: float, settle: float) -> StepMetrics:
        return StepMetrics(STEP, dead, 0.0, rise, rise, over, 0.0, settle, 0.0, 100)

    rows = summarize([m(0.060, 0.30, 0.0, 0.37), m(0.080, 0.32, 0.012, 0.41), m(math.nan, 0.31, 0.004, 0.39)])
    by = {r.field: r for r in rows}
    assert [r.quantity for r in rows] == ["dead time", "10-90 % rise", "overshoot", "within 10 %"]
    assert (by["dead_time_s"].lo, by["dead_time_s"].hi, by["dead_time_s"].count) == (0.060, 0.080, 2)
    assert by["dead_time_s"].total == 3
    assert [r.text() for r in rows] == ["60-80 ms", "0.30-0.32 s", "0-1 %", "0.37-0.41 s"]
    fast = summarize([m(0.021, 0.049, 0.16, 0.17), m(0.032, 0.052, 0.16, 0.17)])
    assert [r.text() for r in fast] == ["21-32 ms", "0.049-0.052 s", "16 %", "0.17 s"]
    assert summarize([m(math.nan, math.nan, math.nan, math.nan)])[0].text() == "-"
