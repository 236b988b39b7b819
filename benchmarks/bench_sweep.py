"""Speed of quadlink sweep (issue 14's targets). Run: python benchmarks/bench_sweep.py

The paper's scenario with quadrotor followers at 2 kHz (plant and attitude), 1 kHz outer, a
Monte Carlo of --samples points over payload +-30 %, wind 0-3 m/s and the disturbance scale
0.5-1.5 (keys that batch), each --duration s: the whole command's wall time (start-up, workers,
rows, summary; no figures) with one local worker, two local workers, and a Dask cluster of
two worker processes on this machine, in scenario-seconds simulated a wall second. The kernels
are compiled once before (a first run on a machine compiles them) and are not counted.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _argv(samples: int, duration: float, out: Path) -> list[str]:
    argv = [sys.executable, "-m", "quadlink", "sweep", "--config", str(ROOT / "configs" / "paper.yaml")]
    argv += [
        "--followers",
        "quadrotor",
        "--vary",
        "rates.attitude_hz=2000:2000",
        "--vary",
        "rates.plant_hz=2000:2000",
    ]
    argv += [
        "--vary",
        "payload=0.7:1.3",
        "--vary",
        "wind_speed_m_s=0:3",
        "--vary",
        "disturbance_scale=0.5:1.5",
    ]
    argv += [
        "--samples",
        str(samples),
        "--duration",
        f"{duration:g}",
        "--out",
        str(out),
        "--quiet",
        "--no-figures",
    ]
    return argv


def _run(samples: int, duration: float, extra: list[str]) -> float:
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        t0 = time.perf_counter()
        subprocess.run(
            [*_argv(samples, duration, Path(tmp) / "out"), *extra], check=True, capture_output=True
        )
        return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--duration", type=float, default=100.0)
    ap.add_argument("--repeat", type=int, default=3, help="runs per case, alternating; the best is reported")
    args = ap.parse_args()
    _run(2, 0.5, ["--workers", "1"])  # compile (or load) the kernels once
    cases: list[tuple[str, list[str]]] = [
        ("1 local worker", ["--workers", "1"]),
        ("2 local workers", ["--workers", "2"]),
    ]
    cluster = None
    try:
        from dask.distributed import LocalCluster

        cluster = LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0"
        )
        cases.append(("Dask cluster, 2 worker processes", ["--cluster", cluster.scheduler_address]))
    except ImportError:
        print("(no Dask: pip install 'quadlink[cluster]' for the cluster case)")
    rows = [["case", "samples x s", "wall [s]", "scenario-s / s", "vs 1 worker"]]
    try:
        walls: dict[str, float] = {}
        for _ in range(args.repeat):  # the cases alternate: this machine's speed drifts
            for name, extra in cases:
                wall = _run(args.samples, args.duration, extra)
                walls[name] = min(walls.get(name, wall), wall)
    finally:
        if cluster is not None:
            cluster.close()
    one = walls["1 local worker"]
    for name, wall in walls.items():
        rate = args.samples * args.duration / wall
        rows.append(
            [name, f"{args.samples} x {args.duration:g}", f"{wall:.1f}", f"{rate:.1f}", f"{one / wall:.2f}x"]
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for k, row in enumerate(rows):
        print("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)))
        if k == 0:
            print("  ".join("-" * w for w in widths))
    print("\ntarget: 2 local workers >= 1.8x one (issue 14)")


if __name__ == "__main__":
    main()
