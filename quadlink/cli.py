"""The ``quadlink`` command line: the composition root (DESIGN.md s2)."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from quadlink.report.jsonfile import write_json

from . import __version__
from .errors import FlightError, QuadlinkError, one_line

if TYPE_CHECKING:
    from quadlink.companion.config import CompanionConfig

EXIT_OK = 0
EXIT_FAILED = 1  # the run itself failed (diverged, limits not met)
EXIT_USAGE = 2  # the user's input was wrong
EXIT_INTERRUPTED = 130  # Ctrl-C, as a shell reports SIGINT


def _default_out(kind: str) -> Path:
    return Path("runs") / f"{kind}-{time.strftime('%Y%m%d-%H%M%S')}"


def _run_sim(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from quadlink.config.scenario import load_scenario, with_duration
    from quadlink.report.metrics import format_table, summary_rows
    from quadlink.report.paper_figures import all_figures

    from .control import JIT_ENABLED
    from .sim import simulate
    from .sim.report import metrics_document
    from .sim.runner import attitude_rate_warnings, sim_progress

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
        scenario = with_duration(scenario, args.duration)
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
        with sim_progress(quiet=args.quiet) as progress:
            result = simulate(sc, progress=None if args.quiet else progress.update)
        doc = metrics_document(result)
        name = "metrics.json" if k == 0 else f"metrics_{ctl}.json"
        write_json(out / name, doc)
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


def _load_flight_config(path: str, duration: float | None) -> Any:
    """The scenario, checked for flight, and its signing keys (warnings printed)."""
    from quadlink.config.fleet_keys import signing_keys
    from quadlink.config.flyable import check_flyable
    from quadlink.config.scenario import load_scenario, with_duration

    scenario = load_scenario(path)
    if duration is not None:
        scenario = with_duration(scenario, duration)
    check_flyable(scenario)
    sim = scenario.flight.sim
    if sim is not None and sim.faults:
        from sitl_mock.faults import FaultSpecError, parse_spec

        try:
            parse_spec(sim.faults, len(scenario.vehicles))
        except FaultSpecError as exc:
            raise QuadlinkError(f"{scenario.source}: sim.faults: {exc}") from None
    keys = signing_keys(scenario)
    for line in keys.warnings:
        print(f"quadlink: {line}", file=sys.stderr)
    return scenario, keys


def _run_check(args: argparse.Namespace) -> int:
    from quadlink.fly.checks import formation_checks

    scenario, keys = _load_flight_config(args.config, None)
    checks = formation_checks(scenario)
    for c in checks:
        print(f"  {'PASS' if c.ok else 'FAIL'}  {c.name}: {c.detail}")
    failed = [c for c in checks if not c.ok]
    if failed:
        raise QuadlinkError(f"{scenario.source}: limits: {failed[0].name}: {failed[0].detail}")
    sim = scenario.flight.sim
    where = (
        f"sim: embedded ({sim.personality}{', lockstep' if sim.lockstep else ''})" if sim else "real links"
    )
    signed = sum(k is not None for k in keys.by_vehicle.values())
    print(
        f"{scenario.source}: OK: {len(scenario.vehicles)} vehicles, {scenario.duration_s:g} s at "
        f"{scenario.rates.outer_hz:g} Hz, gains {scenario.gains_profile}, {where}, "
        f"{f'{signed} of {len(keys.by_vehicle)} links signed' if signed else 'links unsigned'}"
    )
    return EXIT_OK


def _run_fly(args: argparse.Namespace) -> int:
    import signal
    import threading

    from quadlink.fly import embedded
    from quadlink.fly.mission import Mission
    from quadlink.logs.tlog_writer import TlogWriter
    from quadlink.report.metrics import format_table, summary_rows

    scenario, keys = _load_flight_config(args.config, args.duration)
    out = (
        Path(args.out)
        if args.out
        else Path(scenario.flight.log_dir) / f"fly-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise QuadlinkError(f"--out {out}: cannot create the folder: {exc.strerror or exc}") from None
    print(f"quadlink fly: writing to {out}/", file=sys.stderr)
    log = (lambda text: None) if args.quiet else (lambda text: print(text, file=sys.stderr, flush=True))
    tlog = TlogWriter(out / "flight.tlog")
    fleet = None
    flight: Mission | None = None
    signals_seen: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        signals_seen.append(signum)
        # The first: land every vehicle, then stop. The second: stop waiting for the landing,
        # at the wait's next pass, so that the land commands have all gone out (raised here, it
        # could cut them off). A third leaves at once.
        if flight is not None and len(signals_seen) <= 2:
            flight.stop_requested = True
        else:
            raise KeyboardInterrupt

    # Signal handlers exist only in the main thread (fly run from a thread keeps Python's).
    main_thread = threading.current_thread() is threading.main_thread()
    old = (
        {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)} if main_thread else {}
    )
    try:
        urls = {v.name: v.url for v in scenario.vehicles if v.url}
        if scenario.flight.sim is not None:
            sim = scenario.flight.sim
            log(
                f"quadlink fly: starting the embedded sitl_mock fleet ({sim.personality}, "
                f"{'lockstep' if sim.lockstep else f'{sim.speedup:g}x'})"
            )
            fleet = embedded.start(scenario, out, log, signing_key_file=scenario.flight.signing_key_file)
            urls = fleet.urls
        hover = None
        if fleet is not None and scenario.flight.sim is not None:
            from sitl_mock.personalities import true_hover

            hover = true_hover(scenario.flight.sim.personality, scenario.attitude.loop)
        flight = Mission(
            scenario, urls, tlog, log, embedded=fleet is not None, known_hover=hover, keys=keys.by_vehicle
        )
        result = flight.run()
    finally:
        tlog.close()
        if fleet is not None:
            fleet.stop()
        for sig, handler in old.items():
            signal.signal(sig, handler)
    write_json(out / "metrics.json", result.metrics)
    print(format_table(summary_rows(result.metrics)))
    for e in result.events:
        print(f"  event t = {e.t_mission_s:.2f} s  {e.vehicle}: {e.what}")
    delays = ", ".join(f"{k} {v:.0f}" if v is not None else f"{k} -" for k, v in result.delays_ms.items())
    print(f"loop delay (TIMESYNC, ms): {delays}")
    verdict = "OK" if result.ok else ("INTERRUPTED" if result.interrupted else "NOT OK")
    why = result.metrics.get("verdict")
    if why and not result.interrupted:
        print(f"NOT OK: {why}")
    print(
        f"{verdict}: flight log {result.tlog_path} ({tlog.records} records), metrics {out / 'metrics.json'}"
    )
    if result.interrupted:
        return EXIT_INTERRUPTED
    return EXIT_OK if result.ok else EXIT_FAILED


def _run_replay(args: argparse.Namespace) -> int:
    from .replay.command import run

    if not (math.isfinite(args.speed) and args.speed > 0):
        raise QuadlinkError(f"--speed: expected a positive number (4 plays 4x faster), got {args.speed:g}")
    return run(
        args.logs,
        config=args.config,
        out=Path(args.out) if args.out else _default_out("replay"),
        play=args.play,
        speed=args.speed,
        what_if_path=args.what_if,
        quiet=args.quiet,
    )


def _companion_inertia(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise QuadlinkError(f"--inertia: expected JX,JY,JZ in kg m^2 (three numbers), got {text!r}") from None
    if len(values) != 3:
        raise QuadlinkError(f"--inertia: expected JX,JY,JZ in kg m^2 (three numbers), got {text!r}")
    return values[0], values[1], values[2]


def _companion_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``quadlink companion``."""
    from quadlink.companion.config import LOSS_ACTIONS, MIN_RATE_HZ
    from quadlink.companion.law import (
        DEFAULT_INERTIA,
        DEFAULT_TORQUE_SCALE_RP,
        DEFAULT_TORQUE_SCALE_YAW,
        GAIN_SETS,
    )

    parser.add_argument(
        "--vehicle", required=True, metavar="URL", help="the vehicle's link, e.g. udpin:0.0.0.0:14540"
    )
    parser.add_argument(
        "--listen",
        required=True,
        metavar="URL",
        help="the client side (quadlink fly, a GCS), e.g. udpout:127.0.0.1:14541",
    )
    parser.add_argument(
        "--rate",
        type=float,
        default=MIN_RATE_HZ,
        metavar="HZ",
        help="loop rate, the attitude stream asked of the vehicle (default %(default)s)",
    )
    parser.add_argument(
        "--gains",
        choices=tuple(GAIN_SETS),
        default="companion-250hz",
        help="attitude RISE gains; checked against --rate and --inertia before the loop runs",
    )
    parser.add_argument(
        "--td-r", type=float, metavar="RAD_S2", help="tracking differentiator r (default: the gain set's)"
    )
    parser.add_argument(
        "--inertia",
        type=str,
        default=",".join(f"{j:g}" for j in DEFAULT_INERTIA),
        metavar="JX,JY,JZ",
        help="the vehicle's inertia [kg m^2], for the gain check only (default: sitl_mock's airframe)",
    )
    parser.add_argument(
        "--torque-scale-rp",
        type=float,
        default=DEFAULT_TORQUE_SCALE_RP,
        metavar="NM",
        help="roll/pitch torque at a normalized 1 [N m] (default: sitl_mock's airframe, 2 x arm x rotor max; "
        "a real vehicle's comes from its airframe)",
    )
    parser.add_argument(
        "--torque-scale-yaw",
        type=float,
        default=DEFAULT_TORQUE_SCALE_YAW,
        metavar="NM",
        help="yaw torque at a normalized 1 [N m] (default: sitl_mock's airframe)",
    )
    parser.add_argument(
        "--hover-throttle",
        type=float,
        default=0.5,
        help="normalized thrust that hovers (held on setpoint loss)",
    )
    parser.add_argument(
        "--loss-timeout",
        type=float,
        default=0.5,
        metavar="S",
        help="vehicle time [s] without a setpoint that counts as lost (default %(default)s)",
    )
    parser.add_argument(
        "--hold-s",
        type=float,
        default=1.0,
        metavar="S",
        help="level hold [s] after a loss, before the action (default %(default)s)",
    )
    parser.add_argument(
        "--loss-action",
        choices=LOSS_ACTIONS,
        default="land",
        help="after the hold: land (MAV_CMD_NAV_LAND), hold (PX4 AUTO.LOITER), or none (keep level); "
        "default %(default)s",
    )
    parser.add_argument(
        "--target-system", type=int, metavar="ID", help="the vehicle's system id (default: the first heard)"
    )
    parser.add_argument("--quiet", action="store_true", help="no status lines")


def companion_config(args: argparse.Namespace) -> CompanionConfig:
    """The CompanionConfig that ``quadlink companion``'s options ask for (checked when it runs)."""
    from quadlink.companion.config import CompanionConfig

    return CompanionConfig(
        vehicle_url=args.vehicle,
        listen_url=args.listen,
        rate_hz=args.rate,
        gains_name=args.gains,
        td_r=args.td_r,
        inertia=_companion_inertia(args.inertia) if isinstance(args.inertia, str) else tuple(args.inertia),
        torque_scale_rp=args.torque_scale_rp,
        torque_scale_yaw=args.torque_scale_yaw,
        hover_throttle=args.hover_throttle,
        loss_timeout_s=args.loss_timeout,
        hold_s=args.hold_s,
        loss_action=args.loss_action,
        target_system=args.target_system,
        quiet=args.quiet,
    )


def _run_companion(args: argparse.Namespace) -> int:
    """Run until Ctrl-C or SIGTERM; 0 then. User errors raise QuadlinkError."""
    import signal
    import threading

    from quadlink.companion.loop import Companion

    stop = threading.Event()

    def on_signal(_signum: int, _frame: object) -> None:
        stop.set()

    old: dict[int, object] = {}
    if threading.current_thread() is threading.main_thread():
        old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        companion = Companion(companion_config(args))
        companion.run(stop.is_set)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]
    print("quadlink companion: stopped", file=sys.stderr)
    return 0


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
    rep.set_defaults(func=_run_replay)
    check = sub.add_parser(
        "check",
        help="validate a flight config without connecting to anything",
        description="Read and validate every key of a flight config, and check the formation's "
        "geometry against its limits (separation, geofence). Nothing is connected.",
    )
    check.add_argument("--config", required=True, help="flight YAML")
    check.set_defaults(func=_run_check)
    from quadlink.companion import loop as companion

    comp = sub.add_parser(
        "companion",
        help="the attitude RISE beside one vehicle: SET_ATTITUDE_TARGET in, torque out",
        description=" ".join((companion.__doc__ or "").split("\n\n")[0].replace("``", "").split()),
    )
    _companion_arguments(comp)
    comp.set_defaults(func=_run_companion)
    from quadlink.fly import characterize

    char = sub.add_parser(
        "characterize",
        help="measure one vehicle's attitude response (roll/pitch steps from a hover) and fit its model",
        description="Step one vehicle's roll and pitch by SET_ATTITUDE_TARGET at 50 Hz from a hover, "
        "record ATTITUDE at 100 Hz in its own time, and print per axis its dead time (to 5 % of the "
        "step), 10-90 % rise, overshoot and time until within 10 %, and a first-order-plus-dead-time "
        "model for the flight config. Refuses a vehicle on the ground unless --takeoff is given; "
        "Ctrl-C lands.",
    )
    characterize.add_arguments(char)
    char.set_defaults(func=characterize.run_from_args)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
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
