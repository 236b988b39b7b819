"""``sim: embedded``: the sitl_mock fleet ``quadlink fly`` starts for a config's vehicles
(``quadlink.fly.embedded`` builds its scenario), and what sitl_mock demands of the rest of
the config: its vehicles step their plant and send telemetry on a 250 Hz tick.

Keys::

    sim: embedded | none
       | {mode: embedded | none, personality: px4 | ardupilot, lockstep: true, speedup: 10,
          faults: "loss=0.1,delay=0.02", seed: 1, companion: rise | stock, lockstep_timeout_s: 3,
          noise_position_m: 0, noise_attitude_rad: 0, onboard_log: false, ready_after_s: 0,
          heading_deg: null}
"""

from __future__ import annotations

from dataclasses import dataclass

from quadlink.config.bounds import MAX_WAIT_S
from quadlink.config.node import Node, show

SITL_MOCK_TICK_HZ = 250.0  # sitl_mock's telemetry tick: its plant steps a whole number of times per tick


@dataclass(frozen=True)
class SimConfig:
    """``sim: embedded``: quadlink fly starts a sitl_mock fleet for the config's vehicles."""

    personality: str = "px4"
    lockstep: bool = True
    speedup: float = 10.0  # pace while nobody answers in lockstep (preflight, landing)
    faults: str = ""  # sitl_mock's --faults syntax
    seed: int = 1
    companion: str = "rise"
    lockstep_timeout_s: float = 3.0  # generous: a busy machine must not break the lockstep
    noise_position_m: float = 0.0
    noise_attitude_rad: float = 0.0
    onboard_log: bool = False  # each vehicle also writes its own log (PX4 .ulg / ArduPilot .bin)
    ready_after_s: float = 0.0  # the vehicles' estimate is valid after this (SITL: PX4 5 s, ArduPilot 38 s)
    heading_deg: float | None = None  # compass heading they boot with; None: the reference's yaw


def read_sim(root: Node) -> SimConfig | None:
    """``sim:``; None: no embedded fleet (the config's vehicles are reached at their urls)."""
    given = root.name_or_child(
        "sim", "none", ("embedded", "none"), "embedded, none or a mapping with mode: embedded"
    )
    if isinstance(given, str):
        return SimConfig() if given == "embedded" else None
    s = given
    mode = s.choice("mode", "embedded", ("embedded", "none"))
    cfg = SimConfig(
        personality=s.choice("personality", "px4", ("px4", "ardupilot")),
        lockstep=s.boolean("lockstep", True),
        speedup=s.number("speedup", 10.0, positive=True, maximum=1000.0),
        faults=s.raw("faults", "") or "",
        seed=s.integer("seed", 1, maximum=2**32 - 1),
        companion=s.choice("companion", "rise", ("rise", "stock")),
        lockstep_timeout_s=s.number("lockstep_timeout_s", 3.0, positive=True, maximum=MAX_WAIT_S),
        noise_position_m=s.number("noise_position_m", 0.0, minimum=0.0, maximum=100.0),
        noise_attitude_rad=s.number("noise_attitude_rad", 0.0, minimum=0.0, maximum=3.2),
        onboard_log=s.boolean("onboard_log", False),
        ready_after_s=s.number("ready_after_s", 0.0, minimum=0.0, maximum=MAX_WAIT_S),
        heading_deg=s.optional_number("heading_deg"),
    )
    if not isinstance(cfg.faults, str) or len(cfg.faults) > 1000 or not cfg.faults.isprintable():
        s.fail(
            s.key("faults"), f"expected a fault spec such as 'loss=0.1,delay=0.02', got {show(cfg.faults)}"
        )
    s.finish()
    return cfg if mode == "embedded" else None
