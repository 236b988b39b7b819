"""What ``quadlink sim``, ``check``, ``fly`` and ``replay`` do with their options."""

from __future__ import annotations

import argparse
import importlib
import math
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from quadlink.errors import QuadlinkError, one_line
from quadlink.report.jsonfile import write_json

from .exits import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK


def _default_out(kind: str) -> Path:
    return Path("runs") / f"{kind}-{time.strftime('%Y%m%d-%H%M%S')}"


def _run_sim(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from quadlink.config.scenario import load_scenario, with_duration
    from quadlink.control import JIT_ENABLED
    from quadlink.report.metrics import format_table, summary_rows
    from quadlink.sim import simulate
    from quadlink.sim.report import metrics_document
    from quadlink.sim.runner import attitude_rate_warnings, sim_progress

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
    # The plotting library loads on the other core while the kernels run (they hold no GIL);
    # started earlier, it would only contend with this thread's own imports.
    plotting = _background_import("quadlink.report.paper_figures")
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
    for path in plotting().all_figures(runs, out):
        print(f"  wrote {path}", file=sys.stderr)
    print(f"results in {out}/")
    return status


def _background_import(name: str) -> Callable[[], Any]:
    """Start importing module ``name`` in a thread; the returned call waits for it and gives
    the module (an import error is raised there, as a plain import would)."""
    box: dict[str, Any] = {}

    def load() -> None:
        try:
            box["module"] = importlib.import_module(name)
        except BaseException as exc:  # handed to the waiting thread
            box["error"] = exc

    thread = threading.Thread(target=load, name=f"import {name}", daemon=True)
    thread.start()

    def wait() -> Any:
        thread.join()
        if "error" in box:
            raise box["error"]
        return box["module"]

    return wait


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
    view = _live_view(args)
    if view is not None:
        from quadlink.fly.live import hello

        view.send(hello(scenario))
    log = _fly_log(args.quiet, view)
    tlog = TlogWriter(out / "flight.tlog")
    fleet = None
    flight: Mission | None = None
    result = None
    report: Path | None = None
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
            scenario,
            urls,
            tlog,
            log,
            embedded=fleet is not None,
            known_hover=hover,
            keys=keys.by_vehicle,
            view=view,
        )
        result = flight.run()
    finally:
        # Landed first (Mission.run), then the log closed, then drawn: the report never
        # stands between a vehicle and its landing.
        tlog.close()
        if fleet is not None:
            fleet.stop()
        for sig, handler in old.items():
            signal.signal(sig, handler)
        if result is None:  # the flight raised: whatever it flew is still reported
            if view is not None:
                view.close("flight failed")
            _report_if_flown(args, flight, scenario, out)
    if view is not None and flight is not None and flight.live is not None:
        result.metrics["view"] = {
            **flight.live.figures(),
            "frames_dropped": view.frames_dropped,
            "messages_lost": view.lost_messages,
        }
    write_json(out / "metrics.json", result.metrics)
    print(format_table(summary_rows(result.metrics)))
    for e in result.events:
        print(f"  event t = {e.t_mission_s:.2f} s  {e.vehicle}: {e.what}")
    delays = ", ".join(f"{k} {v:.0f}" if v is not None else f"{k} -" for k, v in result.delays_ms.items())
    print(f"loop delay (TIMESYNC, ms): {delays}")
    if view is not None:
        view.close("flight over" if result.ok else "flight not OK")
    report = _report_if_flown(args, flight, scenario, out)
    verdict = "OK" if result.ok else ("INTERRUPTED" if result.interrupted else "NOT OK")
    why = result.metrics.get("verdict")
    if why and not result.interrupted:
        print(f"NOT OK: {why}")
    shown = f", report {report}" if report is not None else ""
    print(
        f"{verdict}: flight log {result.tlog_path} ({tlog.records} records), "
        f"metrics {out / 'metrics.json'}{shown}"
    )
    if result.interrupted:
        return EXIT_INTERRUPTED
    return EXIT_OK if result.ok else EXIT_FAILED


def _fly_log(quiet: bool, view: Any) -> Any:
    """The flight's console log: printed (unless quiet) and, with a view, shown there too."""
    from quadlink.view.messages import log_event

    def log(text: str) -> None:
        if not quiet:
            print(text, file=sys.stderr, flush=True)
        if view is not None:
            view.send(log_event(text))

    return log


def _view_port(value: str) -> int:
    try:
        port = int(value)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise QuadlinkError(f"--view: expected a TCP port 0-65535 (0: any free one), got {value!r}")
    return port


def _view_at(args: argparse.Namespace, default_on: bool) -> tuple[str, int, bool] | None:
    """(host, port, may another port do) of the view the options ask for, or None."""
    from quadlink.view.sockets import DEFAULT_PORT

    if getattr(args, "no_view", False):
        return None
    asked = args.view is not None or args.view_host is not None
    if not (asked or default_on):
        return None
    host = args.view_host or "127.0.0.1"
    if args.view is None:
        return host, DEFAULT_PORT, True
    return host, _view_port(args.view), False


def _live_view(args: argparse.Namespace) -> Any:
    """fly's view, on when asked, or by default when the terminal is interactive."""
    from quadlink.view.publisher import LiveView

    at = _view_at(args, default_on=sys.stderr.isatty() and not args.quiet)
    if at is None:
        return None
    host, port, any_port = at
    try:
        view = LiveView(host, port)
    except QuadlinkError:
        if not any_port:
            raise
        view = LiveView(host, 0)  # the default port is taken (another flight's view): any other
    print(f"quadlink fly: view at {view.url}", file=sys.stderr, flush=True)
    return view


def _report_if_flown(args: argparse.Namespace, flight: Any, scenario: Any, out: Path) -> Path | None:
    """The replay report of a flight that armed anything, into out/report/; None when there
    was no flight to report or --no-report. A failure to draw is said in one line: the flight's
    own verdict stands."""
    from quadlink.replay.command import flight_report

    if args.no_report or flight is None or not any(v.armed_by_us for v in flight.vehicles):
        return None
    print("quadlink fly: drawing the report", file=sys.stderr, flush=True)
    try:
        index = flight_report(out / "flight.tlog", scenario, out / "report")
    except KeyboardInterrupt:
        print("quadlink fly: report interrupted: not written", file=sys.stderr)
        return None
    except Exception as exc:  # the flight's verdict stands whatever the drawing did
        print(f"quadlink fly: report not written: {one_line(exc)}", file=sys.stderr)
        return None
    print(f"quadlink fly: report {index}", file=sys.stderr)
    return index


def _run_replay(args: argparse.Namespace) -> int:
    from quadlink.replay.command import run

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
        view_at=(at[0], at[1]) if (at := _view_at(args, default_on=False)) is not None else None,
    )
