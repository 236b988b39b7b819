"""``quadlink companion``: its options, the config they make, and the loop they run."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from quadlink.errors import QuadlinkError

if TYPE_CHECKING:
    from quadlink.companion.config import CompanionConfig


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
