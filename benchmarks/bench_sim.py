"""Speed of the offline simulator (issue 2's targets). Run: python benchmarks/bench_sim.py

Prints, for the paper scenario at 1 kHz: wall time and real-time factor with (a) point-mass
followers, (b) quadrotor followers, and a batch of 100 randomized scenarios (mass +-30 %, wind,
disturbance amplitude) at 2 kHz with (c) the paper's point-mass followers and (d) quadrotor
followers (seven quadrotors a scenario); then (e, f) the whole ``quadlink sim`` command on
configs/paper.yaml with each follower model, start-up and figures included.
Compilation is excluded (kernels are compiled once and cached on disk) and reported apart.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from quadlink.config.scenario import Rates, load_scenario
from quadlink.sim import Variation, simulate

ROOT = Path(__file__).resolve().parents[1]


def _row(name: str, sim_s: float, wall: float, target: str) -> list[str]:
    return [name, f"{sim_s:g}", f"{wall:.2f}", f"{sim_s / wall:.1f}x", target]


def _whole_command(followers: str) -> float:
    """Wall time of ``quadlink sim --config configs/paper.yaml`` as a user runs it: start-up,
    kernels loaded from the cache, the run, metrics and every figure written."""
    with tempfile.TemporaryDirectory(prefix="bench_sim_") as out:
        argv = [sys.executable, "-m", "quadlink", "sim", "--config", str(ROOT / "configs" / "paper.yaml")]
        argv += ["--followers", followers, "--out", out, "--quiet"]
        t0 = time.perf_counter()
        subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--batch", type=int, default=100, help="scenarios in the batch case (c)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per case; the best is reported")
    args = ap.parse_args()
    base = load_scenario(ROOT / "configs" / "paper.yaml")
    rows = [["case", "simulated [s]", "wall [s]", "real-time factor", "target"]]
    t0 = time.perf_counter()
    warm = simulate(replace(base, duration_s=0.01))
    compile_s = time.perf_counter() - t0
    for label, fol, target in (
        ("(a) point-mass followers, 1 kHz", "point-mass", ""),
        ("(b) quadrotor followers, 1 kHz", "quadrotor", ">= 50x"),
    ):
        s = replace(base, followers_model=fol)
        best = min(simulate(s).wall_s for _ in range(args.repeat))
        rows.append(_row(label, s.duration_s, best, target))
    rng = np.random.default_rng(2)
    variations = [
        Variation(
            mass_scale=float(rng.uniform(0.7, 1.3)),
            wind_enu_m_s=(float(rng.uniform(-3, 3)), float(rng.uniform(-3, 3)), 0.0),
            disturbance_scale=float(rng.uniform(0.5, 1.5)),
        )
        for _ in range(args.batch)
    ]
    fast = Rates(outer_hz=1000.0, attitude_hz=2000.0, plant_hz=2000.0)
    diverged = []
    for label, fol in (("(c)", "point-mass"), ("(d)", "quadrotor")):
        s = replace(base, rates=fast, followers_model=fol)
        r = simulate(s, variations=variations, record_hz=10.0)
        name = f"{label} batch of {args.batch}, 2 kHz, {fol} followers"
        rows.append(_row(name, s.duration_s * args.batch, r.wall_s, "< 60 s wall"))
        rows[-1][1] = f"{args.batch} x {s.duration_s:g}"
        diverged.append(f"{label}: {r.diverged_reason or 'none diverged'}")
    for label, fol in (
        ("(e) the whole quadlink sim command, point-mass", "point-mass"),
        ("(f) the whole quadlink sim command, quadrotor", "quadrotor"),
    ):
        best = min(_whole_command(fol) for _ in range(args.repeat))
        rows.append(_row(label, base.duration_s, best, ">= 20x"))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for k, row in enumerate(rows):
        print("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)))
        if k == 0:
            print("  ".join("-" * w for w in widths))
    print(f"\nfirst call (compile or load cached kernels): {compile_s:.1f} s; batches: {'; '.join(diverged)}")
    del warm


if __name__ == "__main__":
    main()
