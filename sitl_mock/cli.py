"""``sitl-mock`` (or ``python -m sitl_mock``): run a simulated fleet until stopped."""

from __future__ import annotations

import argparse
import math
import signal
import sys
from typing import Any

from quadlink.errors import QuadlinkError, one_line

from .faults import FaultSpecError, parse_spec


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="sitl-mock",
        description="Simulated PX4/ArduPilot quadrotors (the paper's model) speaking MAVLink 2 on "
        "loopback, for MAVSDK, pymavlink, ground stations and quadlink.",
    )
    ap.add_argument(
        "--vehicles", type=int, default=None, metavar="N", help="how many (default 1, or the scenario's)"
    )
    ap.add_argument("--personality", choices=("px4", "ardupilot"), default="px4")
    ap.add_argument(
        "--speedup", type=float, default=1.0, metavar="K", help="K times real time (free-running)"
    )
    ap.add_argument(
        "--base-port",
        default=None,
        metavar="P",
        help="stands where 14540 (px4) or 5760 (ardupilot) stands; the other ports move with it; "
        "'auto': a free block, printed as 'sitl-mock: base port P'",
    )
    ap.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback only)")
    ap.add_argument("--signing-key", metavar="HEX", help="MAVLink 2 signing key, 64 hex digits")
    ap.add_argument(
        "--signing-key-file",
        metavar="FILE",
        help="the signing key from a file of 64 hex digits (off the command line, which others can read)",
    )
    ap.add_argument(
        "--faults", metavar="SPEC", help="e.g. loss=0.1,delay=0.02,jitter=0.01 (see sitl_mock.faults)"
    )
    ap.add_argument(
        "--scenario", metavar="FILE", help="spawn points, home, noise, faults, disturbances (YAML)"
    )
    ap.add_argument("--lockstep", action="store_true", help="advance only when every vehicle has answered")
    ap.add_argument("--lockstep-hz", type=float, default=50.0, metavar="HZ", help="lockstep control period")
    ap.add_argument(
        "--lockstep-timeout",
        type=float,
        default=1.0,
        metavar="S",
        help="wall seconds to wait for a vehicle's answer before running on without it",
    )
    ap.add_argument(
        "--attitude",
        choices=("autopilot", "companion"),
        default=None,
        help="autopilot (default): each vehicle flies its autopilot's own attitude and thrust path; "
        "companion: the companion loop a vehicle carrying quadlink hosts",
    )
    ap.add_argument(
        "--companion",
        choices=("rise", "stock"),
        default=None,
        help="the companion loop (--attitude companion)",
    )
    ap.add_argument(
        "--ready-after",
        type=float,
        default=None,
        metavar="S",
        help="the estimate is valid (position sent, arming allowed) S simulated seconds after boot "
        "(default: the personality's, 38 ardupilot, 5 px4)",
    )
    ap.add_argument(
        "--heading",
        type=float,
        default=None,
        metavar="DEG",
        help="compass heading every vehicle boots with (0 = north, the default, as SITL), unless the "
        "scenario gives a vehicle its yaw_deg",
    )
    ap.add_argument(
        "--duration", type=float, default=None, metavar="S", help="stop after S simulated seconds"
    )
    ap.add_argument(
        "--onboard-log",
        metavar="DIR",
        help="write each vehicle's onboard log into DIR, as the autopilot would: vehicle<N>.ulg "
        "(px4, a ULog) or vehicle<N>.bin (ardupilot, a dataflash log), N its system id",
    )
    ap.add_argument(
        "--parent", type=int, default=None, metavar="PID", help="stop when process PID exits (embedded use)"
    )
    return ap


def _signing_key(args: argparse.Namespace) -> bytes | None:
    if args.signing_key and args.signing_key_file:
        raise QuadlinkError("--signing-key, --signing-key-file: expected one of the two")
    text, what = args.signing_key, "--signing-key"
    if args.signing_key_file:
        what = f"--signing-key-file {args.signing_key_file}"
        try:
            with open(args.signing_key_file, "rb") as f:
                text = f.read(4097).decode("ascii", errors="replace").strip()
        except OSError as exc:
            raise QuadlinkError(f"{what}: cannot read it: {exc.strerror or exc}") from None
    if not text:
        return None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise QuadlinkError(f"{what}: expected 64 hexadecimal digits") from None
    if len(key) != 32:
        raise QuadlinkError(f"{what}: expected 32 bytes (64 hex digits), got {len(key)}")
    return key


def config_from_args(args: argparse.Namespace) -> Any:
    from .config import FleetConfig
    from .scenario import load

    kw: dict[str, Any] = {}
    if args.scenario:
        kw = load(args.scenario, args.vehicles)
    spec = args.faults if args.faults is not None else kw.pop("faults_spec", None)
    kw.pop("faults_spec", None)
    n = args.vehicles if args.vehicles is not None else kw.get("n", 1)
    if n < 1 or n > 1000:
        raise QuadlinkError(f"--vehicles: expected 1 to 1000, got {n}")
    if "spawn_enu" in kw and len(kw["spawn_enu"]) != n:
        raise QuadlinkError(f"--vehicles {n}: the scenario places {len(kw['spawn_enu'])} vehicles")
    kw["n"] = n
    if not (0 < args.lockstep_hz <= 250.0 and (250.0 / args.lockstep_hz).is_integer()):
        raise QuadlinkError(
            f"--lockstep-hz: expected a rate that divides the 250 Hz tick evenly (50, 125, 250, ...), "
            f"got {args.lockstep_hz:g}"
        )
    if not args.speedup > 0:
        raise QuadlinkError(f"--speedup: expected a factor > 0, got {args.speedup}")
    key = _signing_key(args)
    faults = None
    if spec:
        try:
            faults = parse_spec(spec, n)
        except FaultSpecError as exc:
            raise QuadlinkError(f"--faults: {exc}") from None
    if args.companion:
        kw["companion"] = args.companion
    if args.attitude:
        kw["attitude"] = args.attitude
    if args.ready_after is not None:
        if not (math.isfinite(args.ready_after) and args.ready_after >= 0.0):
            raise QuadlinkError(f"--ready-after: expected seconds >= 0, got {args.ready_after:g}")
        kw["ready_after_s"] = args.ready_after
    if args.heading is not None:
        if not math.isfinite(args.heading):
            raise QuadlinkError(f"--heading: expected compass degrees, got {args.heading:g}")
        kw["heading_deg"] = args.heading
    if args.onboard_log:
        kw["onboard_log"] = args.onboard_log
    if not args.lockstep_timeout > 0:
        raise QuadlinkError(f"--lockstep-timeout: expected seconds > 0, got {args.lockstep_timeout}")
    base_port = None
    if args.base_port == "auto":
        from .harness import free_base_port

        base_port = free_base_port(n, args.personality, args.host)
    elif args.base_port is not None:
        if not (str(args.base_port).isdigit() and 0 < int(args.base_port) < 65536):
            raise QuadlinkError(f"--base-port: expected a port 1-65535 or auto, got {args.base_port!r}")
        base_port = int(args.base_port)
    return FleetConfig(
        personality=args.personality,
        speedup=args.speedup,
        base_port=base_port,
        host=args.host,
        signing_key=key,
        faults=faults,
        lockstep=args.lockstep,
        lockstep_hz=args.lockstep_hz,
        lockstep_timeout_s=args.lockstep_timeout,
        **kw,
    )


def _stopper(stopping: list[int], parent: int | None) -> Any:
    """should_stop for the fleet: a signal, or (checked once a second) the parent gone, so
    that a fleet started by a ``quadlink fly`` that was killed -9 does not run on forever."""
    import os
    import time

    next_check = [0.0]

    def should_stop() -> bool:
        if stopping:
            return True
        if parent is not None and time.monotonic() >= next_check[0]:
            next_check[0] = time.monotonic() + 1.0
            if os.getppid() != parent:
                stopping.append(0)  # latched: every caller of should_stop must see it
                return True
        return False

    return should_stop


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg = config_from_args(args)
        from .fleet import Fleet

        fleet = Fleet(cfg)
    except QuadlinkError as exc:
        print(f"sitl-mock: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"sitl-mock: error: cannot open the vehicles' ports: {exc.strerror or exc}", file=sys.stderr)
        return 2
    stopping: list[int] = []

    def stop(signum: int, _frame: object) -> None:
        stopping.append(signum)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    with fleet:
        mode = "lockstep" if cfg.lockstep else f"{cfg.speedup:g}x real time"
        attitude = (
            "the autopilot's attitude path" if cfg.attitude == "autopilot" else f"companion {cfg.companion}"
        )
        print(
            f"sitl-mock: {cfg.n} {cfg.personality} vehicle(s), {mode}, physics {cfg.physics_hz:g} Hz, "
            f"{attitude}, estimate valid after {fleet.readiness.ready_s:g} s",
            flush=True,
        )
        for line in fleet.endpoints():
            print(line, flush=True)
        default_base = 5760 if cfg.personality == "ardupilot" else 14540
        print(f"sitl-mock: base port {cfg.base_port or default_base}", flush=True)
        if cfg.onboard_log is not None:
            print(f"sitl-mock: onboard logs in {cfg.onboard_log}", flush=True)
        print("sitl-mock: ready", flush=True)
        fleet.run(_stopper(stopping, args.parent), duration_s=args.duration)
        print(f"sitl-mock: stopped at t = {fleet.t:.2f} s", flush=True)
        for v in fleet.links:  # what each vehicle was sent and did not take, for whoever ran it
            c = v.counters
            print(
                f"sitl-mock: vehicle {v.sysid - 1} input: received {c.received}, bad data {c.bad_data}, "
                f"not for us {c.not_for_us}, nonsense {c.nonsense}, "
                f"signature rejected {c.signature_rejected}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
