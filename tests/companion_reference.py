"""A scripted, socket-free flight of a small fleet driven through ``Fleet.tick()``, for the check
that ``attitude: companion`` flies exactly as sitl_mock did before the autopilot attitude paths
existed (tests/data/companion_reference.json was recorded with this script on the code of
commit e8cebc1, the last one without them):

    PYTHONPATH=<a checkout of e8cebc1> python tests/companion_reference.py tests/data/companion_reference.json

Each case flies offboard attitude setpoints (tilted, climbing), the autopilot's own takeoff, hold
and land, and on ArduPilot both GUIDED thrust readings; the snapshots are the plant state, the
thrust and the torque produced, every 0.2 s, as exact hexadecimal floats.
"""

from __future__ import annotations

import json
import math
import sys
from typing import Any

CASES = [
    {"name": "px4-rise", "personality": "px4", "companion": "rise"},
    {"name": "px4-stock", "personality": "px4", "companion": "stock"},
    {"name": "ardupilot-rise", "personality": "ardupilot", "companion": "rise"},
]
SECONDS = 6.0


def _setpoint(Setpoint: Any, t: float, k: int) -> Any:
    roll = math.radians(8.0) if 2.0 <= t < 3.0 else 0.0
    pitch = math.radians(-6.0) if 3.0 <= t < 3.6 else 0.0
    yaw = math.pi / 2 + (math.radians(20.0) if t >= 2.5 else 0.0)  # facing north, then a turn
    thrust = 0.62 if t < 2.0 else 0.52
    return Setpoint("attitude", t, eta_enu_flu=(roll, pitch, yaw), thrust=thrust + 0.01 * k)


def fly(case: dict[str, Any], extra: dict[str, Any]) -> list[list[str]]:
    """Snapshots of a case; ``extra`` holds the FleetConfig keys the code under test needs."""
    from sitl_mock.autopilot import Setpoint
    from sitl_mock.config import FleetConfig
    from sitl_mock.fleet import Fleet
    from sitl_mock.harness import free_base_port

    personality = case["personality"]
    cfg = FleetConfig(
        n=2,
        personality=personality,
        companion=case["companion"],
        base_port=free_base_port(2, personality),
        **extra,
    )
    out: list[list[str]] = []
    with Fleet(cfg, log=lambda _s: None) as f:
        a0, a1 = f.autopilots
        if personality == "ardupilot":
            a0.params["GUID_OPTIONS"] = 8.0  # vehicle 0: throttle; vehicle 1: climb rate
            for ap in (a0, a1):
                ap.set_mode("GUIDED", f.t, True)
        ticks = round(SECONDS / f.tick_s)
        for tick in range(ticks):
            t = f.t
            landed = [bool(f.state.landed[i]) for i in range(2)]
            if personality == "px4":
                if t < 4.5:
                    a0.on_setpoint(_setpoint(Setpoint, t, 0))
                if tick == 10:
                    a0.arm(True, landed[0])
                    a1.arm(True, landed[1])
                if tick == 300:  # 1.2 s of stream: OFFBOARD is allowed
                    a0.set_mode("OFFBOARD", t, landed[0])
                    a1.takeoff(2.0, t, landed[1])
            else:
                if t < 4.5:
                    a0.on_setpoint(_setpoint(Setpoint, t, 0))
                    sp = _setpoint(Setpoint, t, 1)
                    sp.thrust = 0.75 if t < 2.5 else 0.5  # a climb, then hold (climb-rate reading)
                    a1.on_setpoint(sp)
                if tick == 10:
                    a0.arm(True, landed[0])
                    a1.arm(True, landed[1])
            if tick == round(4.5 / f.tick_s):  # both land (POSITION mode, the autopilot's own loop)
                for ap, lnd in ((a0, landed[0]), (a1, landed[1])):
                    ap.set_mode(ap.personality.land, t, lnd)
            f.tick()
            if tick % 50 == 49:
                s = f.state
                row: list[str] = [float(f.t).hex()]
                for i in range(2):
                    row += [float(v).hex() for v in s.x[i]]
                    row += [float(s.u[i]).hex()] + [float(v).hex() for v in s.tau[i]]
                out.append(row)
    return out


def main(path: str) -> None:
    data = {c["name"]: fly(c, {}) for c in CASES}
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=0)
    print(f"wrote {path}: {', '.join(f'{k} {len(v)} snapshots' for k, v in data.items())}")


if __name__ == "__main__":
    main(sys.argv[1])
