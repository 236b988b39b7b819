"""The boundary under load: 1,000,000 random and mutated MAVLink frames into a running
``quadlink fly`` flight. Run: python benchmarks/bench_fuzz.py [--frames N] [--seed S]

The shipped configs/formation.yaml (seven vehicles, the embedded sitl_mock fleet in lockstep)
is flown for its 100 s; over the first ``--fuzz-s`` simulated seconds of the mission a second
sender sends the frames (``tests/fuzzframes.py``: bit flips, truncations, length fields that
lie, random payloads under a valid CRC, NaN / inf / huge values in valid frames, wrong system
ids, MAVLink 1, unknown ids, garbage), half to quadlink's port of each vehicle's link (its
datagram fast path and pymavlink's parser), half to each vehicle's own port (sitl_mock's
parser and handlers). The pace follows the vehicles' clock. Printed: frames sent and their
rate, what each side refused, both processes' largest RSS, the setpoints checked and how many
were bad (non-finite, thrust outside 0..1, tilt over the limit), and the flight's verdict.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.fuzzframes import fuzz_flight  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--fuzz-s", type=float, default=80.0, help="simulated seconds the frames are spread over")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="quadlink-fuzz-"))
    r = fuzz_flight(
        ROOT / "configs" / "formation.yaml",
        out,
        frames=args.frames,
        seed=args.seed,
        fuzz_sim_s=args.fuzz_s,
        n_vehicles=7,
        max_tilt_deg=45.0,
        timeout_s=7200.0,
    )
    m = r.metrics
    refused = sum(n for v in m.get("refused", {}).values() for n in v.values())
    bad = sum(v["bad"] for v in m.get("links", {}).values())
    c = list(r.sitl_counters.values())
    total = sum(r.sent.values())
    rate = total / r.fuzz_wall_s if r.fuzz_wall_s > 0 else math.nan
    rows = [
        [
            "frames sent (to quadlink / to the vehicles)",
            f"{total} ({r.sent['quadlink']} / {r.sent['vehicle']})",
        ],
        ["over", f"{r.fuzz_sim_s:.1f} s simulated, {r.fuzz_wall_s:.1f} s wall: {rate:,.0f} frames/s"],
        ["quadlink: refused (decode checks) / link bad", f"{refused} / {bad}"],
        [
            "sitl_mock: bad data / not for us / nonsense",
            " / ".join(str(sum(x[k] for x in c)) for k in ("bad_data", "not_for_us", "nonsense")),
        ],
        [
            "RSS max (at fuzz start): quadlink / sitl_mock",
            f"{r.rss_max_mb['quadlink']:.0f} MB ({r.rss_at_start_mb['quadlink']:.0f}) / "
            f"{r.rss_max_mb['sitl_mock']:.0f} MB ({r.rss_at_start_mb['sitl_mock']:.0f})",
        ],
        ["setpoints checked / bad", f"{r.setpoints} / {len(r.bad_setpoints)} {'; '.join(r.bad_setpoints)}"],
        ["tracebacks", ", ".join(r.tracebacks) or "none"],
        ["flight", f"exit {r.exit_code}, completed {m.get('completed')}, lost {m.get('vehicles_lost')}"],
        ["verdict", m.get("verdict") or "OK"],
    ]
    w = max(len(a) for a, _ in rows)
    print(f"{'':{w}}  (flight in {out})")
    for a, b in rows:
        print(f"{a:{w}}  {b}")


if __name__ == "__main__":
    main()
