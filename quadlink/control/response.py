"""Step-response figures and a first-order-plus-dead-time (FOPDT) fit of a measured record.

Pure numpy: no I/O and no clock; every time is the caller's (a vehicle's own ``time_boot_ms``
in seconds, say). It serves ``quadlink characterize`` (an autopilot's attitude loop measured by
steps, DESIGN.md s6) and in-flight identification, where the input is whatever was commanded.

Conventions, in the style of python-control's ``step_info``:

- A record is ``t_s`` (N,) [s], increasing (sorted and de-duplicated here, non-finite samples
  dropped), with ``y`` (N,) in any unit (rad for an attitude). Sampling may jitter and a sample
  or two may be missing: crossings are interpolated linearly between the samples around them,
  and a crossing across a hole wider than ``MAX_GAP_SAMPLES`` typical sample intervals is not
  claimed (NaN).
- A step of ``y_before -> y_target`` at ``t_step_s`` is described by the normalized response
  ``r(t) = (y(t) - y_before) / (y_target - y_before)``: 0 before, 1 on target, whatever the sign.
- Every figure is a float; a figure the record cannot give (too short, never crossed, a hole
  where it crossed) is NaN. ``measure_step`` returns None when the record cannot give any.

Definitions (DESIGN.md s6, the reference step test):

- dead time: from the step until r first reaches 0.05 (5 % of the step);
- 10-90 % rise: from r first reaching 0.1 to r first reaching 0.9;
- overshoot: max(r) - 1 over the record after the step, as a fraction of the step (>= 0);
- within 10 %: from the step until r enters [0.9, 1.1] for good (to the end of the record).

A level counts as reached at the first sample at or beyond it whose next sample is too: one
noise spike does not make an early crossing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]
NAN = float("nan")

DEAD_LEVEL = 0.05  # fraction of the step that ends the dead time
RISE_LO, RISE_HI = 0.1, 0.9
SETTLE_BAND = 0.1  # "within 10 %"
MIN_SAMPLES_AFTER = 5  # fewer samples after the step: no figures at all
MIN_SAMPLES_SETTLED = 3  # samples inside the band after entering it, for "for good"
MAX_GAP_SAMPLES = 4.5  # a crossing over a wider hole (in typical intervals) is not claimed: two
# samples lost make a hole of 3 intervals, plus jitter
BASELINE_S = 0.2  # the noise before the step is measured over this much of the record [s]
MAX_NOISE_FRAC = 0.1  # baseline noise (std) above this fraction of the step: no figures
MAX_NOISE_DEAD_FRAC = 0.02  # above this, the 5 % crossing cannot be told from noise: no dead time
ZOOM_PASSES = 6  # the FOPDT grid search's refinements, each 4x finer: 5 ms -> about 1 us
GRID_ELEMENTS = 1 << 20  # model samples evaluated at once by the FOPDT grid search (memory bound)
LN9 = float(np.log(9.0))  # 10-90 % rise of a first-order lag, in time constants
LN_1_095 = float(np.log(1.0 / 0.95))  # 5 % of a first-order lag's step, in time constants


@dataclass(frozen=True)
class StepMetrics:
    """The figures of one step. Times [s] are from the step; NaN where the record cannot say.

    step_rad: y_target - y_before, signed, in the unit of y (rad for an attitude).
    """

    step_rad: float
    dead_time_s: float  # step -> r = 0.05
    t10_s: float  # step -> r = 0.1
    t90_s: float  # step -> r = 0.9
    rise_s: float  # t90_s - t10_s
    overshoot_frac: float  # max(r) - 1, >= 0 (0.16 is 16 %)
    peak_s: float  # step -> the sample where r peaks
    settle_10_s: float  # step -> inside [0.9, 1.1] for good
    noise_frac: float  # std of y over the BASELINE_S before the step / |step|; NaN if too few samples
    samples: int  # samples after the step that were used

    @property
    def valid(self) -> bool:
        """Every figure is there."""
        figures = (self.dead_time_s, self.rise_s, self.overshoot_frac, self.settle_10_s)
        return bool(np.all(np.isfinite(figures)))


class FopdtFit(NamedTuple):
    """A first-order-plus-dead-time model, tau y' + y = K u(t - L) (+ a constant offset)."""

    dead_time_s: float  # L
    time_constant_s: float  # tau
    gain: float  # K
    rms: float  # root mean square of y - model, in the unit of y


@dataclass(frozen=True)
class SummaryRow:
    """One figure over several steps: its range, in SI (s, or a fraction for the overshoot)."""

    quantity: str  # "dead time", "10-90 % rise", "overshoot", "within 10 %"
    field: str  # the StepMetrics field it summarizes
    lo: float  # smallest value over the steps that have one; NaN if none has
    hi: float
    count: int  # steps with a value
    total: int  # steps given

    def text(self) -> str:
        """The range as the reference table writes it: ``60-80 ms``, ``0.30-0.32 s``, ``0-1 %``."""
        if self.count == 0:
            return "-"
        if self.field == "dead_time_s":
            return _range(self.lo * 1e3, self.hi * 1e3, 0, "ms")
        if self.field == "overshoot_frac":
            return _range(self.lo * 100.0, self.hi * 100.0, 0, "%")
        return _range(self.lo, self.hi, 2 if self.hi >= 0.1 else 3, "s")


SUMMARY_FIELDS = (
    ("dead time", "dead_time_s"),
    ("10-90 % rise", "rise_s"),
    ("overshoot", "overshoot_frac"),
    ("within 10 %", "settle_10_s"),
)


def _range(lo: float, hi: float, decimals: int, unit: str) -> str:
    a, b = (f"{x:.{decimals}f}" for x in (lo, hi))
    a, b = (x.lstrip("-") if float(x) == 0.0 else x for x in (a, b))  # no "-0"
    return f"{a} {unit}" if a == b else f"{a}-{b} {unit}"


# ---------------------------------------------------------------------- a record
def _record(t_s: ArrayLike, *series: ArrayLike, keep_last: bool = False) -> tuple[Array, ...]:
    """(t, *series) as float64, finite rows only, sorted by t, one row per time (the first of
    a repeated time, or with keep_last the last: a command given twice at once holds the later)."""
    t = np.asarray(t_s, dtype=np.float64)
    cols = [np.asarray(s, dtype=np.float64) for s in series]
    if t.ndim != 1 or any(c.shape != t.shape for c in cols):
        shapes = ", ".join(str(c.shape) for c in cols)
        raise ValueError(f"expected 1-D arrays of one length, got t {t.shape} and {shapes}")
    keep = np.isfinite(t)
    for c in cols:
        keep &= np.isfinite(c)
    t, cols = t[keep], [c[keep] for c in cols]
    order = np.argsort(t, kind="stable")
    t, cols = t[order], [c[order] for c in cols]
    if t.size > 1:
        new = np.diff(t) > 0.0
        one = np.concatenate([new, [True]]) if keep_last else np.concatenate([[True], new])
        t, cols = t[one], [c[one] for c in cols]
    return (t, *cols)


def _typical_dt(t: Array) -> float:
    d = np.diff(t)
    return float(np.median(d)) if d.size else NAN


def _first_reach(t: Array, r: Array, level: float, start: int, max_gap: float) -> float:
    """When r first reaches level (rising through it), linearly interpolated; index ``start``
    is the last sample before the step. NaN if never reached, reached already at ``start``,
    or reached across a hole wider than max_gap."""
    above = r >= level
    if above[start]:
        return NAN
    confirmed = above[start + 1 :].copy()
    confirmed[:-1] &= above[start + 2 :]  # the next sample beyond it too (the last stands alone)
    hits = np.flatnonzero(confirmed)
    if hits.size == 0:
        return NAN
    i = start + 1 + int(hits[0])
    return _interp_crossing(t, r, i, level, max_gap)


def _interp_crossing(t: Array, r: Array, i: int, level: float, max_gap: float) -> float:
    """The time r crosses level between samples i - 1 and i."""
    t0, t1, r0, r1 = t[i - 1], t[i], r[i - 1], r[i]
    if t1 - t0 > max_gap:
        return NAN
    if r1 == r0:
        return float(t1)
    return float(t0 + (level - r0) / (r1 - r0) * (t1 - t0))


def measure_step(
    t_s: ArrayLike,
    y: ArrayLike,
    t_step_s: float,
    y_before: float,
    y_target: float,
    *,
    t_end_s: float | None = None,
) -> StepMetrics | None:
    """The figures of the step ``y_before -> y_target`` commanded at ``t_step_s``.

    t_s: (N,) sample times [s]; y: (N,) the measured response (rad for an attitude);
    t_step_s: when the step was commanded, on the same clock [s]; y_before: the response's
    level before the step (its measured mean, or the previous command); y_target: the level
    commanded; t_end_s: samples at or after it are not used (the next step) [s].

    Returns None when the record cannot give any figure: no sample before the step, fewer
    than ``MIN_SAMPLES_AFTER`` after it, or baseline noise above ``MAX_NOISE_FRAC`` of the
    step. Otherwise every figure it can give, NaN for the others (see the module's docstring).
    Raises ValueError for arrays of different shapes or a step of zero or NaN size.
    """
    step = float(y_target) - float(y_before)
    if not np.isfinite(step) or step == 0.0:
        raise ValueError(f"step from {y_before} to {y_target}: expected two different finite levels")
    t, yy = _record(t_s, y)
    if t_end_s is not None:
        t, yy = t[t < t_end_s], yy[t < t_end_s]
    n_before = int(np.searchsorted(t, t_step_s, side="left"))  # samples strictly before the step
    if n_before == 0 or t.size - n_before < MIN_SAMPLES_AFTER:
        return None
    base = yy[:n_before][t[:n_before] >= t_step_s - BASELINE_S]
    noise = float(np.std(base)) / abs(step) if base.size >= 3 else NAN
    if noise > MAX_NOISE_FRAC:
        return None
    start = n_before - 1  # the last sample before the step: crossings interpolate from it
    t, r = t[start:] - t_step_s, (yy[start:] - y_before) / step
    max_gap = MAX_GAP_SAMPLES * _typical_dt(t)
    dead = _first_reach(t, r, DEAD_LEVEL, 0, max_gap)
    if noise > MAX_NOISE_DEAD_FRAC:
        dead = NAN
    t10 = _first_reach(t, r, RISE_LO, 0, max_gap)
    t90 = _first_reach(t, r, RISE_HI, 0, max_gap)
    after = r[1:]
    k_peak = int(np.argmax(after)) + 1
    overshoot = max(0.0, float(r[k_peak]) - 1.0) if np.isfinite(t90) else NAN
    return StepMetrics(
        step_rad=step,
        dead_time_s=dead,
        t10_s=t10,
        t90_s=t90,
        rise_s=t90 - t10,
        overshoot_frac=overshoot,
        peak_s=float(t[k_peak]),
        settle_10_s=_settle(t, r, max_gap),
        noise_frac=noise,
        samples=int(after.size),
    )


def _settle(t: Array, r: Array, max_gap: float) -> float:
    """When r enters [1 - SETTLE_BAND, 1 + SETTLE_BAND] for good; NaN if the record ends
    before ``MIN_SAMPLES_SETTLED`` samples inside it."""
    outside = np.flatnonzero(np.abs(r - 1.0) > SETTLE_BAND)
    if outside.size == 0:
        return NAN  # inside before the step: not a step
    j = int(outside[-1])
    if r.size - 1 - j < MIN_SAMPLES_SETTLED:
        return NAN
    level = 1.0 + (SETTLE_BAND if r[j] > 1.0 else -SETTLE_BAND)
    return float(np.maximum(0.0, _interp_crossing(t, r, j + 1, level, max_gap)))  # NaN stays NaN


# ---------------------------------------------------------------------- FOPDT
def fopdt_from_step_metrics(m: StepMetrics) -> tuple[float, float]:
    """(dead_time_s, time_constant_s) of the FOPDT that has m's 5 % time and 10-90 % rise:
    t5 = L + tau ln(1/0.95), t90 - t10 = tau ln 9. A cross-check of ``fit_fopdt``: exact for a
    first-order lag, an approximation for anything that overshoots. NaN where m has no figure."""
    tau = m.rise_s / LN9
    return m.dead_time_s - tau * LN_1_095, tau


def _lag_at(t_u: Array, u: Array, tau: float, idx: NDArray[np.intp], dq: Array) -> Array:
    """z(q) of tau z' = u(t) - z, u held from each of its times t_u (zero-order hold), z at rest
    at u[0] before t_u[0]; the queries q are given as the index of the last u-time at or before
    each (-1: before the record) and the time since it (dq >= 0)."""
    # z at the u-times by the exact recurrence z[j+1] = u[j] + (z[j] - u[j]) e^(-dt_j / tau),
    # in closed form: z_k = e^(-s_k) (z_b + sum_{b<=j<k} u_j (e^(s_j+1) - e^(s_j))), s = t / tau
    # counted from block starts b, blocks short enough (s < 400) that e^s cannot overflow.
    s_all = (t_u - t_u[0]) / tau
    z = np.empty_like(u)
    z[0] = u[0]
    b = 0
    n = u.size
    while b < n - 1:
        e = min(int(np.searchsorted(s_all, s_all[b] + 400.0, side="right")), n)
        if e <= b + 2:  # one interval of 400 tau or more: the recurrence itself, e^-s underflows
            z[b + 1] = u[b] + (z[b] - u[b]) * float(np.exp(-(s_all[b + 1] - s_all[b])))
            b += 1
            continue
        s = s_all[b:e] - s_all[b]
        es = np.exp(s)
        terms = u[b : e - 1] * np.diff(es)
        z[b + 1 : e] = (z[b] + np.cumsum(terms)) / es[1:]
        b = e - 1
    i = np.maximum(idx, 0)
    out = u[i] + (z[i] - u[i]) * np.exp(-dq / tau)
    return np.where(idx < 0, u[0], out)


def _fit_grid(
    t: Array, y: Array, t_u: Array, u: Array, dead: Array, taus: Array
) -> tuple[float, float, float, float]:
    """The best (L, tau, K, rms) over a grid: for each (L, tau) the model K z(t - L) + c with
    K and c by linear least squares."""
    yc = y - float(np.mean(y))
    syy = float(yc @ yc)
    best = (np.inf, NAN, NAN, NAN)
    rows = max(1, GRID_ELEMENTS // t.size)  # dead times per pass: bounded memory on long records
    for c0 in range(0, dead.size, rows):
        chunk = dead[c0 : c0 + rows]
        q = t[None, :] - chunk[:, None]  # (nL, N) the command's times the samples respond to
        idx = np.searchsorted(t_u, q, side="right") - 1
        dq = q - t_u[np.maximum(idx, 0)]
        for tau in taus:
            x = _lag_at(t_u, u, float(tau), idx, dq)  # (nL, N)
            xc = x - x.mean(axis=1, keepdims=True)
            sxx = np.einsum("ij,ij->i", xc, xc)
            sxy = xc @ yc
            ok = sxx > 1e-300 * max(1.0, syy)
            k = np.where(ok, sxy / np.where(ok, sxx, 1.0), np.nan)
            sse = np.where(ok, syy - k * sxy, np.inf)
            i = int(np.argmin(sse))
            if sse[i] < best[0]:
                best = (float(sse[i]), float(chunk[i]), float(tau), float(k[i]))
    sse_best, dead_best, tau_best, k_best = best
    return dead_best, tau_best, k_best, float(np.sqrt(max(0.0, sse_best) / t.size))


def fit_fopdt(
    t_s: ArrayLike,
    u: ArrayLike,
    y: ArrayLike,
    *,
    t_u_s: ArrayLike | None = None,
    max_dead_time_s: float = 0.5,
    dead_time_step_s: float = 0.005,
    time_constant_range_s: tuple[float, float] = (1e-3, 5.0),
) -> FopdtFit:
    """Fit tau y' + y = K u(t - L) + c to a commanded-vs-measured record, by least squares.

    t_s: (N,) sample times of y [s]; y: (N,) the measured response; u: the command, held
    from each of its times until the next (zero-order hold, as a setpoint is), given at the
    sample times ((N,), the default) or at its own times ``t_u_s`` ((M,): the moments it was
    commanded, which removes the up-to-one-sample bias of sampling a step late). The command
    is taken to have held its first value since long before the record (the response at rest).

    How: for every dead time L on a grid (0 to ``max_dead_time_s`` by ``dead_time_step_s``)
    and every time constant tau on a log grid over ``time_constant_range_s``, the lag's unit
    response to the delayed command is computed exactly (piecewise-constant input, any
    sampling), and the gain K and a constant offset c (a trim; not returned) follow by linear
    least squares; the best pair's neighbourhood (+-2 grid spacings) is then searched again on
    grids 4x finer, ``ZOOM_PASSES`` times (to about 1 us and 0.005 % of tau). Returns
    (dead_time_s, time_constant_s, gain, rms of the residual in the unit of y). Raises
    ValueError for mismatched arrays, fewer than 10 samples, or a command that never changes
    (nothing to identify). Cost: about 7,000 model evaluations of N samples (0.4 s for 17 s
    at 100 Hz).
    """
    if t_u_s is None:
        t, uu, yy = _record(t_s, u, y)
        t_u = t
    else:
        t, yy = _record(t_s, y)
        t_u, uu = _record(t_u_s, u, keep_last=True)
    if t.size < 10 or t_u.size < 1:
        raise ValueError(f"expected at least 10 samples, got {t.size}")
    during = uu[t_u <= t[-1]]
    if during.size < 2 or not np.ptp(during) > 0.0:
        raise ValueError("the command never changes during the record: nothing to identify")
    lo, hi = time_constant_range_s
    if not (0.0 < lo < hi and max_dead_time_s >= 0.0 and dead_time_step_s > 0.0):
        raise ValueError("expected 0 < time constant lo < hi, max dead time >= 0, dead-time step > 0")
    dead = np.arange(0.0, max_dead_time_s + 0.5 * dead_time_step_s, dead_time_step_s)
    taus = np.geomspace(lo, hi, 49)
    dead_best, tau_best, _, _ = _fit_grid(t, yy, t_u, uu, dead, taus)
    # Zoom: +-2 spacings of the last grid (L and tau are correlated: the best grid point can sit
    # a spacing off the valley's floor), 17 points, so each pass is 4x finer.
    step, ratio = dead_time_step_s, float(taus[1] / taus[0])
    for _ in range(ZOOM_PASSES):
        dead = np.clip(dead_best + np.linspace(-2.0 * step, 2.0 * step, 17), 0.0, max_dead_time_s)
        taus = tau_best * np.geomspace(ratio**-2.0, ratio**2.0, 17)
        dead_best, tau_best, k_best, rms = _fit_grid(t, yy, t_u, uu, np.unique(dead), taus)
        step, ratio = step / 4.0, ratio**0.25
    return FopdtFit(dead_best, tau_best, k_best, rms)


def fopdt_response(
    t_s: ArrayLike, t_u_s: ArrayLike, u: ArrayLike, dead_time_s: float, time_constant_s: float, gain: float
) -> Array:
    """The FOPDT model's response (N,) at times t_s to the command u (M,) held from its times
    t_u_s, starting at rest at gain * u[0]: the model ``fit_fopdt`` fits, for plots and tests."""
    t = np.asarray(t_s, dtype=np.float64)
    t_u, uu = _record(t_u_s, u, keep_last=True)
    q = t - dead_time_s
    idx = np.searchsorted(t_u, q, side="right") - 1
    dq = q - t_u[np.maximum(idx, 0)]
    return gain * _lag_at(t_u, uu, time_constant_s, idx, dq)


def summarize(metrics: list[StepMetrics]) -> list[SummaryRow]:
    """The range of each figure over the steps (one row each: dead time, 10-90 % rise,
    overshoot, within 10 %), the ranges over the steps that have the figure."""
    rows = []
    for quantity, name in SUMMARY_FIELDS:
        values = np.array([getattr(m, name) for m in metrics], dtype=np.float64)
        ok = values[np.isfinite(values)]
        lo = float(ok.min()) if ok.size else NAN
        hi = float(ok.max()) if ok.size else NAN
        rows.append(SummaryRow(quantity, name, lo, hi, int(ok.size), len(metrics)))
    return rows


__all__ = [
    "FopdtFit",
    "StepMetrics",
    "SummaryRow",
    "fit_fopdt",
    "fopdt_from_step_metrics",
    "fopdt_response",
    "measure_step",
    "summarize",
]
