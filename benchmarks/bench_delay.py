"""The loop against link delay (issue 4): follower pulse peak and leader error of the shipped
formation, flown over MAVLink by ``quadlink fly`` against the embedded sitl_mock fleet
(lockstep), with a one-way delay injected on every link in both directions, with and
without the state prediction. Run: python benchmarks/bench_delay.py [--duration 20]

The pulse is the first d_F gust (t = 10 s); the leader's error is its mean |e| over the last
10 s (it climbs at 0.1 m/s throughout). A row per (delay, prediction, gains).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]


def fly(
    base: dict[str, Any], delay_ms: float, prediction: bool, gains: str, seconds: float, tmp: Path
) -> dict[str, Any]:
    cfg = json.loads(json.dumps(base))
    cfg["gains"] = gains
    cfg.setdefault("flight", {})["prediction"] = prediction
    cfg["sim"]["faults"] = f"delay={delay_ms / 1000.0:g}" if delay_ms else ""
    name = f"d{delay_ms:g}-{'pred' if prediction else 'raw'}-{gains}"
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg), encoding="utf-8")
    out = tmp / name
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "quadlink",
            "fly",
            "--config",
            str(path),
            "--out",
            str(out),
            "--duration",
            f"{seconds:g}",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    metrics = out / "metrics.json"
    if not metrics.exists():
        return {"error": (proc.stderr.strip().splitlines() or ["no output"])[-1]}
    return json.loads(metrics.read_text(encoding="utf-8"))


def row(doc: dict[str, Any]) -> tuple[str, str, str, str]:
    if "error" in doc:
        return ("-", "-", "-", doc["error"][:60])
    vs = doc["vehicles"]
    peaks = [
        e["peak_norm_m"]
        for v in vs.values()
        if v.get("role") == "follower"
        for e in v.get("events", [])
        if abs(e["t_s"] - 10.0) < 1e-6
    ]
    leader = next(v for v in vs.values() if v.get("role") == "leader")
    delay = max((d for d in doc.get("loop_delay_ms", {}).values() if d is not None), default=float("nan"))
    lost = ", ".join(doc.get("vehicles_lost", [])) or "none"
    if not peaks and doc.get("events"):
        e = doc["events"][0]
        lost = f"ended at {e['t_s']:.1f} s: {e['what'][:50]}"
    return (
        f"{1000 * max(peaks):.0f}" if peaks else "-",
        f"{1000 * leader.get('steady_mean_norm_m', float('nan')):.2f}",
        f"{delay:.0f}",
        "diverged" if doc.get("diverged") else lost,
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="mission length [s] (the pulse is at 10 s)")
    ap.add_argument("--delays", default="0,10,20,40", help="one-way delays [ms]")
    ap.add_argument("--gains", default="paper,real-link", help="gain profiles to compare")
    args = ap.parse_args()
    base = yaml.safe_load((ROOT / "configs" / "formation.yaml").read_text(encoding="utf-8"))
    head = (
        "one-way delay [ms]",
        "prediction",
        "gains",
        "follower pulse peak [mm]",
        "leader |e| [mm]",
        "measured loop delay [ms]",
        "lost",
    )
    rows = [head]
    with tempfile.TemporaryDirectory() as tmp:
        for gains in args.gains.split(","):
            for d in (float(x) for x in args.delays.split(",")):
                for pred in (True, False):
                    doc = fly(base, d, pred, gains, args.duration, Path(tmp))
                    r = (f"{d:g}", "on" if pred else "off", gains, *row(doc))
                    rows.append(r)
                    print("  " + "  ".join(r), file=sys.stderr, flush=True)
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    for k, r in enumerate(rows):
        print("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)))
        if k == 0:
            print("  ".join("-" * w for w in widths))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
