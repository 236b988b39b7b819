"""Autopilot -> physics: each vehicle's control mode and what it tracks (``Autopilot.control``)
written into its row of the batched state (``vehicle.FleetState``): position and velocity
targets (hold, takeoff, land at the autopilots' landing speeds), attitude and thrust, body
rates integrated into an attitude, torque; and the loops' restart when the mode changes.

``FleetTargets`` is a part of ``fleet.Fleet``: the names annotated below are the fleet's state
it reads and writes.
"""

from __future__ import annotations

import math
from typing import Any

from . import frames
from .autopilot import Autopilot
from .vehicle import (
    ATTITUDE,
    CLIMB_RATE,
    IDLE,
    POSITION,
    TORQUE,
    CompanionGains,
    FleetState,
    _restart_companion,
)

LAND_SPEED_HIGH = 1.5  # m/s above LAND_ALT
LAND_SPEED = 0.7  # m/s below it
LAND_ALT = 5.0  # m


class FleetTargets:
    state: FleetState
    autopilots: list[Autopilot]
    t: float
    tick_s: float
    companion: CompanionGains
    _control: list[tuple[int, dict[str, object]]]

    def _apply_autopilots(self) -> None:
        s = self.state
        for i, ap in enumerate(self.autopilots):
            ap.update(self.t, bool(s.landed[i]), bool(s.crashed[i]), s.x[i, 0:3])
            mode, what = ap.control(s.x[i, 0:3], float(s.x[i, 8]))
            previous = self._control[i]
            self._control[i] = (mode, what)
            self._set_row(i, mode, what, changed=(mode != previous[0] or what.keys() != previous[1].keys()))

    def _set_row(self, i: int, mode: int, what: dict[str, Any], changed: bool) -> None:
        s = self.state
        s.mode[i] = mode
        if mode == POSITION:
            if "land" in what:
                # Descend where it is: fast high up, slowly for the last metres (PX4's
                # MPC_LAND_ALT / MPC_LAND_SPEED, ArduPilot's LAND_SPEED_HIGH / LAND_SPEED).
                if changed:
                    s.pos_target[i] = s.x[i, 0:3]
                height = s.x[i, 2] - s.ground_z[i]
                s.pos_target[i, 2] = s.x[i, 2]
                s.vel_target[i] = (0.0, 0.0, -(LAND_SPEED_HIGH if height > LAND_ALT else LAND_SPEED))
            elif "target" in what:
                x, y, z = what["target"]  # type: ignore[misc]
                if not math.isnan(x):
                    s.pos_target[i] = (x, y, z)
                elif changed:  # takeoff: climb where it stands to z above its ground
                    s.pos_target[i] = (s.x[i, 0], s.x[i, 1], s.ground_z[i] + z)
                s.vel_target[i] = 0.0
            elif changed:  # hold where it is
                s.pos_target[i] = s.x[i, 0:3]
                s.vel_target[i] = 0.0
        elif mode == ATTITUDE and "rates" in what:
            if changed:
                s.sp_eta[i] = s.x[i, 6:9]
            s.sp_eta[i] += (
                frames.euler_rates_of(float(s.sp_eta[i, 0]), float(s.sp_eta[i, 1]), what["rates"])
                * self.tick_s
            )  # type: ignore[arg-type]
            s.sp_thrust[i] = what["thrust"]  # type: ignore[assignment]
            s.sp_throttle[i] = what["throttle"]  # type: ignore[assignment]
        elif mode in (ATTITUDE, CLIMB_RATE):
            s.sp_eta[i] = what["eta"]  # type: ignore[assignment]
            if mode == ATTITUDE:
                s.sp_thrust[i] = what["thrust"]  # type: ignore[assignment]
                s.sp_throttle[i] = what["throttle"]  # type: ignore[assignment]
            else:
                s.vel_target[i] = (0.0, 0.0, what["climb"])  # type: ignore[assignment]
        elif mode == TORQUE:
            s.sp_torque[i] = what["torque"]  # type: ignore[assignment]
            s.sp_thrust[i] = what["thrust"]  # type: ignore[assignment]
        if changed and mode != IDLE:
            s.yaw_target[i] = s.x[i, 8]
            s.vel_int[i] = 0.0
            if mode == POSITION:
                s.sp_eta[i] = (0.0, 0.0, s.x[i, 8])
            _restart_companion(s, i, self.companion)
