"""``quadlink characterize``: a vehicle's attitude response, measured by steps (DESIGN.md s6).

Real autopilots' attitude loops are several times slower than the paper assumes, so the outer
loops' gains must come from each vehicle's measured response. From a hover, the command steps
roll and then pitch by SET_ATTITUDE_TARGET at 50 Hz, 0 -> +A -> 0 -> -A -> 0 (every other
cycle -A first, so that the vehicle's drift cancels), each level held ``--hold-s``, while it
records ATTITUDE at 100 Hz in the vehicle's own time; then it measures every step
(``quadlink.control.response``), fits a first-order-plus-dead-time model per axis, prints the
table and writes the model as a flight-config snippet.

Safety: it refuses on the ground unless told to take off; the angle is at most 20 degrees and
the run's length is fixed before it starts; a watch stops the steps, levels the vehicle and
holds it (or lands it, if it took off itself) when the attitude goes more than 10 degrees past
the step, the vehicle sinks 1.5 m below where the test began, or telemetry stops for 0.5 s.
A vehicle taken out of OFFBOARD/GUIDED (a pilot, a failsafe) is left alone. Ctrl-C lands.

Time: setpoints are clocked by the vehicle's ATTITUDE stream and every time is the vehicle's
``time_boot_ms``, so the test runs the same at real time and on a faster simulator.

The decisions (plan, height hold, the watch's verdict, the analysis) are pure functions in
``quadlink.fly.steptest``; the loop that does the IO and calls them is ``steploop``, the run's
phases ``characterization``; this module is the command: its options, the report, the exit.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from quadlink.logs.tlog_writer import TlogWriter

from ..errors import FlightError, QuadlinkError
from .characterization import Characterization, Outcome
from .steploop import Log
from .steptest import (
    CONNECT_TIMEOUT_S,
    HeightHold,
    Options,
    Segment,
    analyse,
    model_lines,
    model_of,
    plan,
    safety_problem,
    table_lines,
    yaml_snippet,
)


# ---------------------------------------------------------------------- the command
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--url",
        required=True,
        help="the vehicle's link: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial device",
    )
    parser.add_argument(
        "--autopilot",
        choices=("auto", "px4", "ardupilot"),
        default="auto",
        help="expected autopilot (default: whichever answers)",
    )
    parser.add_argument(
        "--sysid",
        type=int,
        metavar="N",
        help="the autopilot's system id on a shared link (default: the first heard)",
    )
    parser.add_argument(
        "--angle-deg",
        type=float,
        default=10.0,
        metavar="DEG",
        help="step size [deg], at most 20 (default %(default)g)",
    )
    parser.add_argument(
        "--steps",
        type=int,
        default=2,
        metavar="N",
        help="cycles 0 -> +A -> 0 -> -A -> 0 per axis, 4 steps each (default %(default)s)",
    )
    parser.add_argument(
        "--axes", default="roll,pitch", metavar="AXES", help="roll, pitch or roll,pitch (default %(default)s)"
    )
    parser.add_argument(
        "--hold-s",
        type=float,
        default=1.0,
        metavar="S",
        help="how long each level is held [s, vehicle time], 0.5-5 (default %(default)g)",
    )
    parser.add_argument(
        "--takeoff",
        type=float,
        metavar="ALT_M",
        help="take off to ALT_M [m above the ground] first, and land at the end; without it a "
        "vehicle on the ground is refused",
    )
    parser.add_argument(
        "--hover-throttle",
        type=float,
        metavar="T",
        help="normalized thrust that hovers, 0..1 (default: MPC_THR_HOVER / MOT_THST_HOVER)",
    )
    parser.add_argument(
        "--out",
        metavar="FILE.yaml",
        help="write the model as a flight-config snippet (attitude: {loop, model})",
    )
    parser.add_argument(
        "--tlog", metavar="FILE", help="record every MAVLink message in and out (.tlog, appended to FILE)"
    )
    parser.add_argument(
        "--connect-timeout",
        type=float,
        default=CONNECT_TIMEOUT_S,
        metavar="S",
        help="wall seconds to wait for the autopilot's HEARTBEAT (default %(default)g)",
    )


def options_from_args(args: argparse.Namespace) -> Options:
    opts = Options(
        url=args.url,
        autopilot=args.autopilot,
        sysid=args.sysid,
        angle_rad=math.radians(args.angle_deg),
        steps=args.steps,
        axes=tuple(a.strip() for a in str(args.axes).split(",") if a.strip()),
        hold_s=args.hold_s,
        takeoff_alt_m=args.takeoff,
        hover_throttle=args.hover_throttle,
        out=Path(args.out) if args.out else None,
        tlog=Path(args.tlog) if args.tlog else None,
        connect_timeout_s=args.connect_timeout,
    )
    opts.validate()
    return opts


def report(outcome: Outcome, opts: Options) -> None:
    """The table and the model on stdout; the snippet to --out."""
    print(f"attitude response of {outcome.vehicle}:")
    for line in table_lines(outcome.results):
        print(f"  {line}")
    print("first-order-plus-dead-time fits (tau y' + y = K u(t - L)):")
    for line in model_lines(outcome.results):
        print(f"  {line}")
    model = model_of(outcome.results)
    if model is None:
        return
    dead, tau = model
    model_text = f"{{dead_time_s: {dead:.3f}, time_constant_s: {tau:.3f}}}"
    print(f"config: attitude: {{loop: autopilot, model: {model_text}}}")
    if opts.out is not None and outcome.completed:
        text = yaml_snippet(outcome.results, outcome.vehicle, opts, time.strftime("%Y-%m-%d %H:%M:%S %z"))
        try:
            opts.out.write_text(text, encoding="utf-8")
        except OSError as exc:
            raise QuadlinkError(f"--out {opts.out}: cannot write it: {exc.strerror or exc}") from None
        print(f"wrote {opts.out}")


def run_from_args(args: argparse.Namespace) -> int:
    """``quadlink characterize``: 0 done, 1 a failed run (refused, stopped, not measured),
    130 interrupted (after landing). A second Ctrl-C leaves at once, with a warning."""
    opts = options_from_args(args)
    log: Log = lambda text: print(text, file=sys.stderr, flush=True)  # noqa: E731
    try:
        tlog = TlogWriter(opts.tlog) if opts.tlog is not None else None
    except OSError as exc:
        raise QuadlinkError(f"--tlog {opts.tlog}: cannot open it: {exc.strerror or exc}") from None
    run: Characterization | None = None
    signals_seen: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        signals_seen.append(signum)
        if run is not None and len(signals_seen) == 1:
            run.stop_requested = True  # land, then stop
        else:
            raise KeyboardInterrupt

    old: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        run = Characterization(opts, log, tlog)
        outcome = run.run()
    except KeyboardInterrupt:
        if run is None:
            raise
        s = run.session
        state = f"{'armed' if s.armed else 'disarmed'}, in {s.mode_name}"
        print(
            f"quadlink: warning: interrupted again: {run.where} left {state}, no longer watched "
            "(its own failsafe takes it from here)",
            file=sys.stderr,
        )
        return 130
    finally:
        if tlog is not None:
            tlog.close()
        for sig, handler in old.items():
            signal.signal(sig, handler)
    report(outcome, opts)
    if outcome.interrupted:
        print("INTERRUPTED: the figures above cover the steps flown before Ctrl-C", file=sys.stderr)
        return 130
    measured = all(row.count > 0 for r in outcome.results for row in r.rows)
    if not measured or not outcome.results:
        raise FlightError(
            f"{outcome.vehicle}: flown, but some figure could not be measured on any step (see the table)"
        )
    return 0


__all__ = [
    "Characterization",
    "HeightHold",
    "Options",
    "Segment",
    "add_arguments",
    "analyse",
    "plan",
    "run_from_args",
    "safety_problem",
    "yaml_snippet",
]
