"""The ``quadlink`` command line: the composition root (DESIGN.md s2), the only place that
joins quadlink and sitl_mock."""

from __future__ import annotations

import argparse
import ast
import importlib.util
import sys
from pathlib import Path

from quadlink import __version__
from quadlink.errors import FlightError, QuadlinkError, one_line
from quadlink.view.sockets import DEFAULT_PORT as DEFAULT_VIEW_PORT

from .commands import _run_check, _run_fly, _run_replay, _run_sim
from .companion import _companion_arguments, _run_companion
from .exits import EXIT_FAILED, EXIT_USAGE
from .sweep import run_sweep_command, sweep_arguments


def _view_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """--view [PORT] and --view-host, the same for fly and replay (cli.commands._view_at)."""
    parser.add_argument(
        "--view",
        nargs="?",
        const=str(DEFAULT_VIEW_PORT),
        metavar="PORT",
        help=f"{what} (default port {DEFAULT_VIEW_PORT}; 0: any free port)",
    )
    parser.add_argument(
        "--view-host",
        metavar="HOST",
        help="serve the view on HOST (e.g. 0.0.0.0) instead of loopback: it then needs the token printed",
    )


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; with ``command``, only that subcommand's options are complete
    (the others' help lines are all there): a command's start-up loads only what it needs."""
    parser = argparse.ArgumentParser(
        prog="quadlink",
        description="An offboard RISE + ISMC formation controller for PX4 and ArduPilot quadrotors.",
    )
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
    fly = sub.add_parser(
        "fly",
        help="fly the formation over MAVLink (PX4, ArduPilot, or the embedded sitl_mock fleet)",
        description="Connect to every vehicle in the config, check them, arm, fly the leader's "
        "reference with RISE and the followers' formation with ISMC, land, and write the flight log "
        "and the metrics.",
    )
    fly.add_argument("--config", required=True, help="flight YAML, e.g. configs/formation.yaml")
    fly.add_argument("--out", metavar="DIR", help="output folder (default: runs/fly-<time>/)")
    fly.add_argument("--duration", type=float, metavar="S", help="mission length [s] (default: the config's)")
    fly.add_argument("--quiet", action="store_true", help="no progress or status view")
    _view_arguments(
        fly,
        "serve the live fleet view at http://127.0.0.1:PORT/; on by default when the terminal is interactive",
    )
    fly.add_argument("--no-view", action="store_true", help="no live view")
    fly.add_argument(
        "--no-report",
        action="store_true",
        help="do not draw the replay report into DIR/report/ after the flight",
    )
    fly.set_defaults(func=_run_fly)
    rep = sub.add_parser(
        "replay",
        help="read a flight log (.tlog, PX4 .ulg, ArduPilot .bin): metrics, figures, playback, what-if",
        description="Rebuild every vehicle of a flight log in quadlink's frames, measure it (the formation "
        "metrics need the flight's config), draw it and write an index.html; or play it back onto a "
        "MAVLink link; or re-run the controllers on it with other gains.",
    )
    rep.add_argument(
        "logs",
        nargs="+",
        metavar="LOG",
        help=".tlog, .ulg or .bin; several ULog/dataflash files form one flight",
    )
    rep.add_argument("--config", help="the flight's YAML: the reference and formation, for the errors")
    rep.add_argument("--out", metavar="DIR", help="output folder (default: runs/replay-<time>/)")
    rep.add_argument(
        "--play", metavar="URL", help="send the vehicles' messages onto a link, e.g. udpout:127.0.0.1:14550"
    )
    rep.add_argument("--speed", type=float, default=1.0, help="playback speed-up (default 1)")
    rep.add_argument(
        "--what-if", metavar="GAINS.yaml", help="re-run the controllers with these gains (needs --config)"
    )
    rep.add_argument("--quiet", action="store_true", help="no progress line")
    _view_arguments(
        rep, "serve the log in the fleet view (time slider, play, speed) until Ctrl-C, instead of the figures"
    )
    rep.set_defaults(func=_run_replay)
    check = sub.add_parser(
        "check",
        help="validate a flight config without connecting to anything",
        description="Read and validate every key of a flight config, and check the formation's "
        "geometry against its limits (separation, geofence). Nothing is connected.",
    )
    check.add_argument("--config", required=True, help="flight YAML")
    check.set_defaults(func=_run_check)
    sweep = sub.add_parser(
        "sweep",
        help="how robust is a formation: Monte Carlo or grid studies over payload, wind, disturbances, gains",
        description=_first_paragraph(_docstring("quadlink.sweep")),
    )
    sweep_arguments(sweep)
    sweep.set_defaults(func=run_sweep_command)
    comp = sub.add_parser(
        "companion",
        help="the attitude RISE beside one vehicle: SET_ATTITUDE_TARGET in, torque out",
        description=_first_paragraph(_docstring("quadlink.companion.loop")),
    )
    _companion_arguments(comp)
    comp.set_defaults(func=_run_companion)
    char = sub.add_parser(
        "characterize",
        help="measure one vehicle's attitude response (roll/pitch steps from a hover) and fit its model",
        description="Step one vehicle's roll and pitch by SET_ATTITUDE_TARGET at 50 Hz from a hover, "
        "record ATTITUDE at 100 Hz in its own time, and print per axis its dead time (to 5 % of the "
        "step), 10-90 % rise, overshoot and time until within 10 %, and a first-order-plus-dead-time "
        "model for the flight config. Refuses a vehicle on the ground unless --takeoff is given; "
        "Ctrl-C lands.",
    )
    if command in (None, "characterize"):  # its options live with it, behind heavy imports
        from quadlink.fly import characterize

        characterize.add_arguments(char)
        char.set_defaults(func=characterize.run_from_args)
    return parser


def _docstring(module: str) -> str:
    """A module's docstring, read from its source without importing it (``quadlink sim``
    should not pay for the MAVLink stack to print its own help)."""
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        return ""
    return ast.get_docstring(ast.parse(Path(spec.origin).read_text(encoding="utf-8"))) or ""


def _first_paragraph(doc: str) -> str:
    return " ".join(doc.split("\n\n")[0].replace("``", "").split())


def _command_of(argv: list[str]) -> str | None:
    """The subcommand argv names (its first word that is not an option), if any."""
    return next((a for a in argv if not a.startswith("-")), None)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(_command_of(argv))
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except FlightError as exc:
        print(f"quadlink: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_FAILED
    except QuadlinkError as exc:
        print(f"quadlink: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("quadlink: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
