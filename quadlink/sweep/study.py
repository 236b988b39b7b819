"""A sweep's rows read back as a study: ``summary.json``, figures and ``index.html``.

- the share of samples within tolerance, and how many ended in each outcome;
- the worst cases (diverged first, then the largest disturbance peak) with their inputs;
- along each key, the stable region: samples are put in ``BINS`` equal bins of the key and the
  region is the run of bins around the best one where at least half the samples are ``ok`` (an
  empty bin ends it);
- figures: the share ``ok`` and the peak error against each key, and a heat map of the share
  ``ok`` over each pair of keys.
"""

from __future__ import annotations

import html
import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np

from quadlink.report.jsonfile import write_json

from .rows import OUTCOMES, read_rows
from .spec import SweepSpec

BINS = 10
WORST = 5
STABLE_SHARE = 0.5


def _number(text: str) -> float:
    try:
        return float(text) if text != "" else math.nan
    except ValueError:
        return math.nan


def _table(spec: SweepSpec, out: Path) -> tuple[list[str], dict[str, np.ndarray], np.ndarray]:
    header, rows = read_rows(out / "rows.csv")
    rows.sort(key=lambda r: int(r["sample"]))
    keys = [r.key for r in spec.ranges]
    cols = {
        c: np.array([_number(r.get(c, "")) for r in rows]) for c in header if c not in ("outcome", "reason")
    }
    outcome = np.array([r["outcome"] for r in rows])
    return keys, cols, outcome


def _edges(spec: SweepSpec, key: str) -> np.ndarray:
    r = next(x for x in spec.ranges if x.key == key)
    if spec.grid and r.hi > r.lo:  # one bin per grid point
        pts = np.linspace(r.lo, r.hi, r.points or 5)
        step = pts[1] - pts[0] if pts.size > 1 else 1.0
        return np.concatenate([pts - step / 2, [pts[-1] + step / 2]])
    hi = r.hi if r.hi > r.lo else r.lo + 1e-9
    return np.linspace(r.lo, hi, BINS + 1)


def _binned_share(x: np.ndarray, ok: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(share ok, count) per bin; NaN where a bin is empty."""
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, edges.size - 2)
    count = np.bincount(idx, minlength=edges.size - 1).astype(float)
    good = np.bincount(idx, weights=ok.astype(float), minlength=edges.size - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, good / count, np.nan), count


def stable_region(x: np.ndarray, ok: np.ndarray, edges: np.ndarray) -> dict[str, Any]:
    """The run of bins around the best one with a share ok of at least STABLE_SHARE."""
    share, count = _binned_share(x, ok, edges)
    if np.all(np.isnan(share)) or np.nanmax(share) < STABLE_SHARE:
        return {"lo": None, "hi": None, "share_by_bin": _plain(share), "edges": _plain(edges)}
    best = int(np.nanargmax(share))
    lo = hi = best
    # an empty bin ends the region: nothing was flown there to say it holds
    while lo > 0 and share[lo - 1] >= STABLE_SHARE:
        lo -= 1
    while hi < share.size - 1 and share[hi + 1] >= STABLE_SHARE:
        hi += 1
    return {
        "lo": float(edges[lo]),
        "hi": float(edges[hi + 1]),
        "bounded_below": lo > 0,
        "bounded_above": hi < share.size - 1,
        "share_by_bin": _plain(share),
        "edges": _plain(edges),
        "count_by_bin": _plain(count),
    }


def _plain(a: np.ndarray) -> list[float | None]:
    return [None if not math.isfinite(v) else float(v) for v in a]


def summarize(spec: SweepSpec, out: Path) -> dict[str, Any]:
    keys, cols, outcome = _table(spec, out)
    n = int(outcome.size)
    ok = outcome == "ok"
    peak = np.fmax(
        cols.get("follower_peak_m", np.full(n, np.nan)), cols.get("leader_peak_m", np.full(n, np.nan))
    )
    order = sorted(
        range(n), key=lambda i: (outcome[i] != "diverged", -(peak[i] if math.isfinite(peak[i]) else -1.0))
    )
    worst = [
        {
            "sample": int(cols["sample"][i]),
            "outcome": str(outcome[i]),
            "peak_m": _plain(peak[i : i + 1])[0],
            **{k: float(cols[k][i]) for k in keys},
        }
        for i in order[:WORST]
    ]
    return {
        "samples": n,
        "planned": len(spec.points()),
        "within_tolerance_share": float(ok.mean()) if n else None,
        "outcomes": {o: int(np.count_nonzero(outcome == o)) for o in OUTCOMES},
        "tolerance": {"steady_m": spec.tolerance.steady_m, "peak_m": spec.tolerance.peak_m},
        "worst": worst,
        "stable_region": {k: stable_region(cols[k], ok, _edges(spec, k)) for k in keys} if n else {},
    }


def _figures(spec: SweepSpec, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys, cols, outcome = _table(spec, out)
    if outcome.size == 0:
        return []
    ok = outcome == "ok"
    peak = np.fmax(cols["follower_peak_m"], cols["leader_peak_m"])
    colors = {"ok": "tab:green", "outside": "tab:orange", "limit": "tab:purple", "diverged": "tab:red"}
    paths = []
    for key in keys:
        edges = _edges(spec, key)
        share, _ = _binned_share(cols[key], ok, edges)
        fig, (a, b) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
        a.step(edges, np.concatenate([share, share[-1:]]), where="post")
        a.set_ylabel("share within tolerance")
        a.set_ylim(-0.05, 1.05)
        for o, c in colors.items():
            w = outcome == o
            if np.any(w):
                b.scatter(
                    cols[key][w], np.where(np.isfinite(peak[w]), peak[w], np.nan), s=10, color=c, label=o
                )
        b.set_yscale("log")
        b.set_ylabel("largest disturbance peak [m]")
        b.set_xlabel(key)
        b.legend(fontsize=8)
        fig.tight_layout()
        path = out / f"by_{key.replace('.', '_')}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        paths.append(path)
    for kx, ky in itertools.combinations(keys, 2):
        ex, ey = _edges(spec, kx), _edges(spec, ky)
        ix = np.clip(np.searchsorted(ex, cols[kx], side="right") - 1, 0, ex.size - 2)
        iy = np.clip(np.searchsorted(ey, cols[ky], side="right") - 1, 0, ey.size - 2)
        count = np.zeros((ey.size - 1, ex.size - 1))
        good = np.zeros_like(count)
        np.add.at(count, (iy, ix), 1.0)
        np.add.at(good, (iy, ix), ok.astype(float))
        with np.errstate(invalid="ignore", divide="ignore"):
            share = np.where(count > 0, good / count, np.nan)
        fig, ax = plt.subplots(figsize=(6, 5))
        mesh = ax.pcolormesh(ex, ey, share, vmin=0.0, vmax=1.0, cmap="RdYlGn")
        fig.colorbar(mesh, ax=ax, label="share within tolerance")
        ax.set_xlabel(kx)
        ax.set_ylabel(ky)
        fig.tight_layout()
        path = out / f"map_{kx.replace('.', '_')}__{ky.replace('.', '_')}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        paths.append(path)
    return paths


def _index(spec: SweepSpec, summary: dict[str, Any], figures: list[Path]) -> str:
    e = html.escape
    keys = [r.key for r in spec.ranges]
    lines = [
        "<!doctype html><html><head><meta charset='utf-8'><title>quadlink sweep</title>",
        "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:2px 8px}</style>",
        "</head><body><h1>quadlink sweep</h1>",
        f"<p>{summary['samples']} of {summary['planned']} samples of <code>{e(spec.config)}</code>; "
        f"within tolerance: <b id='share'>{100 * (summary['within_tolerance_share'] or 0):.1f} %</b> "
        f"(steady &le; {spec.tolerance.steady_m:g} m, peak &le; {spec.tolerance.peak_m:g} m).</p>",
        "<table id='outcomes'><tr>"
        + "".join(f"<th>{o}</th>" for o in summary["outcomes"])
        + "</tr><tr>"
        + "".join(f"<td>{v}</td>" for v in summary["outcomes"].values())
        + "</tr></table>",
        "<h2>Stable region along each key</h2>",
        "<table id='regions'><tr><th>key</th><th>from</th><th>to</th></tr>",
    ]
    for k, reg in summary["stable_region"].items():
        lo = (
            "none"
            if reg["lo"] is None
            else f"{reg['lo']:.4g}" + ("" if reg.get("bounded_below") else " (range start)")
        )
        hi = (
            "none"
            if reg["hi"] is None
            else f"{reg['hi']:.4g}" + ("" if reg.get("bounded_above") else " (range end)")
        )
        lines.append(f"<tr><td>{e(k)}</td><td>{lo}</td><td>{hi}</td></tr>")
    lines.append(
        "</table><h2>Worst cases</h2><table id='worst'><tr><th>sample</th><th>outcome</th><th>peak [m]</th>"
        + "".join(f"<th>{e(k)}</th>" for k in keys)
        + "</tr>"
    )
    for w in summary["worst"]:
        pk = "-" if w["peak_m"] is None else f"{w['peak_m']:.4g}"
        lines.append(
            f"<tr><td>{w['sample']}</td><td>{w['outcome']}</td><td>{pk}</td>"
            + "".join(f"<td>{w[k]:.4g}</td>" for k in keys)
            + "</tr>"
        )
    lines.append(
        "</table><p>Every sample: <a href='rows.csv'>rows.csv</a>, "
        "<a href='metrics.jsonl'>metrics.jsonl</a>, <a href='summary.json'>summary.json</a>.</p>"
    )
    lines += [f"<p><img src='{e(p.name)}' alt='{e(p.stem)}'></p>" for p in figures]
    lines.append("</body></html>")
    return "\n".join(lines)


def write_study(spec: SweepSpec, out: Path, figures: bool = True) -> list[Path]:
    """summary.json, the figures and index.html from the rows there are; their paths."""
    summary = summarize(spec, out)
    write_json(out / "summary.json", summary)
    pictures = _figures(spec, out) if figures else []
    (out / "index.html").write_text(_index(spec, summary, pictures), encoding="utf-8")
    return [out / "summary.json", *pictures, out / "index.html"]
