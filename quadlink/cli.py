"""The ``quadlink`` command line: the composition root (DESIGN.md s2)."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from . import __version__
from .errors import QuadlinkError

EXIT_OK = 0
EXIT_FAILED = 1  # the run itself failed (diverged, limits not met)
EXIT_USAGE = 2  # the user's input was wrong
EXIT_INTERRUPTED = 130  # Ctrl-C, as a shell reports SIGINT


def _default_out(kind: str) -> Path:
    return Path("runs") / f"{kind}-{time.strftime('%Y%m%d-%H%M%S')}"


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    tmp.replace(path)


def _run_sim(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from .config import load_scenario
    from .control import JIT_ENABLED
    from .metrics import format_table, summary_rows
    from .plots import all_figures
    from .sim import simulate
    from .sim.report import metrics_document
    from .sim.runner import attitude_rate_warnings, print_progress

    scenario = load_scenario(
        args.config,
        controller=args.controller,
        disturbance=args.disturbance,
        followers=args.followers,
        outer_hz=args.rate,
    )
    if args.duration is not None:
        shortest = 1.0 / scenario.rates.outer_hz
        if not (math.isfinite(args.duration) and args.duration >= shortest):
            raise QuadlinkError(
                f"--duration: expected a finite number of seconds >= {shortest:g} (one outer tick), "
                f"got {args.duration:g}"
            )
        scenario = replace(scenario, duration_s=args.duration)
    out = Path(args.out) if args.out else _default_out("sim")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise QuadlinkError(f"--out {out}: cannot create the folder: {exc.strerror or exc}") from None
    for warning in attitude_rate_warnings(scenario):
        print(f"quadlink: warning: {warning}", file=sys.stderr)
    controllers = [scenario.controller]
    if args.compare:
        controllers.append("pd" if scenario.controller == "rise" else "rise")
    runs = []
    status = EXIT_OK
    for k, ctl in enumerate(controllers):
        sc = replace(scenario, controller=ctl)
        print(
            f"quadlink sim: {sc.name}: {ctl.upper()} controller, {sc.disturbances.preset} disturbances, "
            f"{sc.followers_model} followers, {sc.duration_s:g} s at {sc.rates.outer_hz:g} Hz outer / "
            f"{sc.rates.attitude_hz:g} Hz attitude",
            file=sys.stderr,
        )
        if k == 0 and not args.quiet and JIT_ENABLED:
            print(
                "  loading compiled kernels (the first run on a machine compiles them: about 30 s)",
                file=sys.stderr,
            )
        result = simulate(sc, progress=None if args.quiet else print_progress())
        if result.diverged and not args.quiet:
            print(file=sys.stderr)
        doc = metrics_document(result)
        name = "metrics.json" if k == 0 else f"metrics_{ctl}.json"
        _write_json(out / name, doc)
        print(
            f"\n{ctl.upper()}: {result.t[-1] if result.t.size else 0:.1f} s simulated in "
            f"{result.wall_s:.2f} s ({result.compile_s:.1f} s loading compiled kernels)"
        )
        print(format_table(summary_rows(doc)))
        if result.diverged:
            print(f"DIVERGED: {result.diverged_reason}")
            if k == 0:
                status = EXIT_FAILED
        runs.append((ctl.upper(), result))
        if result.interrupted:
            print(f"INTERRUPTED at t = {result.t[-1]:.2f} s: writing what was simulated", file=sys.stderr)
            status = EXIT_INTERRUPTED
            break
    for path in all_figures(runs, out):
        print(f"  wrote {path}", file=sys.stderr)
    print(f"results in {out}/")
    return status


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="quadlink", description=__doc__)
    parser.add_argument("--version", action="version", version=f"quadlink {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser(
        "sim",
        help="run a scenario in-process against the plant (no MAVLink)",
        description="Run the controllers against the paper's plant in one process.",
    )
    sim.add_argument("--config", required=True, help="scenario YAML, e.g. configs/paper.yaml")
    sim.add_argument("--controller", choices=("rise", "pd"), help="override the config's controller")
    sim.add_argument(
        "--disturbance", choices=("nominal", "increased", "none"), help="Eq. (67), Eq. (68), or none"
    )
    sim.add_argument("--followers", choices=("point-mass", "quadrotor"), help="follower model")
    sim.add_argument("--rate", type=float, metavar="HZ", help="outer-loop rate (position RISE, ISMC)")
    sim.add_argument("--duration", type=float, metavar="S", help="shorten or lengthen the run [s]")
    sim.add_argument("--out", metavar="DIR", help="output folder (default: runs/sim-<time>/)")
    sim.add_argument("--compare", action="store_true", help="also run the other controller; overlay figures")
    sim.add_argument("--quiet", action="store_true", help="no progress line")
    sim.set_defaults(func=_run_sim)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except QuadlinkError as exc:
        print(f"quadlink: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("quadlink: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
