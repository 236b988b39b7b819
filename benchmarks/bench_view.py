"""What the live view costs ``quadlink fly``'s control loop. Run: python benchmarks/bench_view.py

The tick latency (telemetry read -> SET_ATTITUDE_TARGET sent, metrics.json's
``tick_latency_ms``: median, p99, max) of real-time flights against the embedded sitl_mock
fleet, at 7 and 50 vehicles, each flown three ways: without the view (``--no-view``), with it
and nobody watching, and with two headless Chromium browsers (Debian's ``chromium``, through
Playwright) watching the page for the whole flight. Target: the view costs at most 10 % on
p99 (issue 13).

As in bench_fly.py (whose flight runner this uses): quadlink fly is pinned to one core and
everything else (the simulator, the view's own server process, this script and the browsers)
to the other, the way a field laptop's other work runs beside the flight. The 'frames' column
is how many frames each browser drew: a browser that saw nothing would measure nothing.
'frame build' is the flight loop's own time per frame (built, encoded, handed to the
server's socket), from metrics.json's ``view``. Flights of one size are interleaved (none,
view, browsers, none, ...) with --repeat, and the median of each way's p99s is shown beside
every flight's own figures.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_fly

WAYS = ("no view", "view", "view + 2 browsers")
URL = re.compile(r"view at (http://\S+)")


class Browsers:
    """Two Chromium processes, each with the page open, from the view's URL to the flight's end."""

    def __init__(self, count: int) -> None:
        self.count = count
        self.url: str | None = None
        self.got_url = threading.Event()
        self.stop = threading.Event()
        self.frames: list[int] = []
        self.error = ""
        self._text = ""
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def feed(self, text: str) -> None:
        self._text = (self._text + text)[-8192:]
        m = URL.search(self._text)
        if m and not self.got_url.is_set():
            self.url = m.group(1)
            self.got_url.set()

    def _run(self) -> None:
        from playwright.sync_api import sync_playwright

        try:
            with sync_playwright() as p:
                self.got_url.wait()
                if self.stop.is_set() or self.url is None:
                    return
                exe = os.environ.get("QUADLINK_CHROMIUM", "/usr/bin/chromium")
                browsers = [
                    p.chromium.launch(executable_path=exe, args=["--no-sandbox"]) for _ in range(self.count)
                ]
                pages = [b.new_page(viewport={"width": 1400, "height": 1000}) for b in browsers]
                for page in pages:
                    page.goto(self.url)
                while not self.stop.wait(0.5):
                    self.frames = [
                        int(pg.evaluate("() => window.quadlinkView.frames.length")) for pg in pages
                    ]
                for b in browsers:
                    b.close()
        except Exception as exc:  # reported in the table, not raised from a thread
            self.error = f"{type(exc).__name__}: {exc}"

    def close(self) -> None:
        self.stop.set()
        self.got_url.set()
        self.thread.join(timeout=60)


def one(case: bench_fly.Case, way: str, out: Path, args: argparse.Namespace, pins: Any) -> dict[str, Any]:
    browsers = Browsers(2) if way == WAYS[2] else None
    extra = ["--no-view"] if way == WAYS[0] else ["--view", "0"]
    try:
        run = bench_fly.fly(
            case, out, args.duration, pins, extra=extra, on_stderr=browsers.feed if browsers else None
        )
    finally:
        if browsers is not None:
            browsers.close()
    frames = "-" if browsers is None else (" / ".join(str(f) for f in browsers.frames) or "none")
    build = "-"
    if (out / "metrics.json").exists():
        view = json.loads((out / "metrics.json").read_text(encoding="utf-8")).get("view") or {}
        b = view.get("build_ms") or {}
        if b.get("median") is not None:
            build = f"{b['median']:.2f} / {b['p99']:.2f}"
    error = run.error or (browsers.error if browsers else "")
    return {"run": run, "way": way, "frames": frames, "build": build, "error": error}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="7,50", help="fleet sizes, leader included")
    ap.add_argument("--duration", type=float, default=20.0, help="mission length of each flight [s]")
    ap.add_argument("--repeat", type=int, default=1, help="flights of each way per size, interleaved")
    ap.add_argument(
        "--plant-hz", type=float, default=1000.0, help="simulator physics rate (keeps 50 in real time)"
    )
    ap.add_argument("--spacing", type=float, default=3.0)
    args = ap.parse_args()
    sizes = [int(x) for x in args.sizes.split(",") if x.strip()]
    pins = bench_fly.cores()
    if pins is not None:
        os.sched_setaffinity(0, {pins[1]})  # this script and its browsers beside the simulator
        print(
            f"quadlink fly on core {pins[0]}; sitl_mock, the view's server and the browsers on core {pins[1]}"
        )
    print(f"{args.duration:g} s missions at 50 Hz in real time, physics {args.plant_hz:g} Hz\n", flush=True)
    rows = [
        [
            "vehicles",
            "view",
            "ticks",
            "median [ms]",
            "p99 [ms]",
            "max [ms]",
            "frames drawn",
            "frame build med/p99 [ms]",
            "p99 median",
            "vs no view",
            "error",
        ]
    ]
    with tempfile.TemporaryDirectory(prefix="bench_view_") as tmp_name:
        tmp = Path(tmp_name)
        bargs = argparse.Namespace(duration=args.duration, plant_hz=args.plant_hz, spacing=args.spacing)
        for n in sizes:
            case = bench_fly.Case(f"{n} vehicles", n, "px4", bench_fly._write_fleet(tmp, n, bargs, "px4"))
            done: dict[str, list[dict[str, Any]]] = {w: [] for w in WAYS}
            for k in range(args.repeat):
                for way in WAYS:
                    out = tmp / f"n{n}-{WAYS.index(way)}-{k}"
                    r = one(case, way, out, args, pins)
                    done[way].append(r)
                    run = r["run"]
                    print(
                        f"  {n} vehicles, {way}: ticks {run.ticks}, median {bench_fly._ms(run.median_ms)} ms,"
                        " "
                        f"p99 {bench_fly._ms(run.p99_ms)} ms, frames drawn {r['frames']}, "
                        f"frame build {r['build']} ms {r['error']}",
                        flush=True,
                    )
            base = _median_p99(done[WAYS[0]])
            for way in WAYS:
                med = _median_p99(done[way])
                change = f"{100.0 * (med / base - 1.0):+.0f} %" if med is not None and base else "-"
                for r in done[way]:
                    run = r["run"]
                    rows.append(
                        [
                            str(n),
                            way,
                            str(run.ticks),
                            bench_fly._ms(run.median_ms),
                            bench_fly._ms(run.p99_ms),
                            bench_fly._ms(run.max_ms),
                            r["frames"],
                            r["build"],
                            bench_fly._ms(med),
                            change if way != WAYS[0] else "",
                            r["error"],
                        ]
                    )
    print()
    bench_fly.print_rows(rows)


def _median_p99(runs: list[dict[str, Any]]) -> float | None:
    p99 = [r["run"].p99_ms for r in runs if r["run"].p99_ms is not None]
    return statistics.median(p99) if p99 else None


if __name__ == "__main__":
    main()
