"""The IDENTIFYING phase of ``quadlink fly`` (``attitude.identify``): after the switch to
offboard, every vehicle hovering flies its small step test (``identify``), answered telemetry
by telemetry; once all are over, each fit is logged and its vehicle's gains derived again
from it (``gains``). The mission starts after."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from quadlink.config.scenario import Scenario

from ..errors import FlightError
from ..mavlink import codec
from .checks import where
from .control import OuterLoop
from .gains import GainNotes, GainPlanner, fleet_lag_s, loop_delay_s
from .identify import Identification
from .io import FlightIO
from .vehicle import FlightVehicle
from .watch import Watch


class InFlightIdentification:
    def __init__(
        self,
        s: Scenario,
        vehicles: list[FlightVehicle],
        io: FlightIO,
        watch: Watch,
        gains: GainPlanner,
        notes: GainNotes,
        lockstep: bool,
    ) -> None:
        self.s = s
        self.vehicles = vehicles
        self.io = io
        self.log = io.log
        self.watch = watch
        self.gains = gains
        self.notes = notes
        self.lockstep = lockstep

    def begin(self) -> None:
        """Every vehicle in offboard, hovering: measure each one's attitude response."""
        self.log("quadlink fly: identifying each vehicle's attitude response (about 7 s, +-3 deg)")
        for v in self.vehicles:
            pos, a = v.world_position(), v.session.telemetry.attitude
            assert v.profile is not None and pos is not None and a is not None
            v.ident = Identification(v.profile.hover_throttle, float(pos[2]), float(a.euler_enu_flu[2]))

    def send(self, v: FlightVehicle, p: Any) -> None:
        """v's telemetry p answered with its test's setpoint (level at hover once done)."""
        a, pos = v.session.telemetry.attitude, v.world_position()
        if v.ident is None or a is None or pos is None:
            return
        t = p.stamp_ms * 1e-3
        if v.ident.done(t):  # hold level at hover until every vehicle is done
            eta, thrust = np.array([0.0, 0.0, v.ident.yaw_rad]), v.ident.hover_throttle
        else:
            eta, thrust = v.ident.step(t, a.euler_enu_flu, float(pos[2]), float(p.vel_enu[2]))
        if v.ident.problem:
            raise FlightError(f"{where(v)}: identification stopped: {v.ident.problem}")
        v.session.link.send(codec.attitude_target(v.session.sysid, p.stamp_ms, eta, thrust))

    def finished(self) -> bool:
        """Once every vehicle's test is over: fit, log, and derive the gains from the fits."""
        if not all(
            v.ident is not None and v.ident.t0_s is not None and v.ident.done((v.kin_stamp_ms or 0) * 1e-3)
            for v in self.vehicles
        ):
            return False
        s = self.s
        for v in self.vehicles:
            assert v.ident is not None and v.profile is not None and v.loop is not None
            model, what = v.ident.model()
            if model is None:
                self.log(f"  {v.name}: identification: {what}: flying the configured response")
                self.watch.event(v, f"identification failed ({what})")
                continue
            v.identified = model
            self.log(f"  {v.name}: identified {what}")
            self.io.log_text(
                f"ql {v.name}: ident {model.dead_time_s * 1e3:.0f} ms {model.time_constant_s:.3f} s"[:50]
            )
            response = self.gains.response(v.cfg, v.session.autopilot)
            response = replace(response, attitude=model)
            delay = loop_delay_s(s, fleet_lag_s(self.vehicles), self.lockstep)
            gains, note = self.gains.gains(v.cfg, v.session.autopilot, v.profile.weight_n, delay, response)
            self.notes.say(v.name, note)
            v.loop = OuterLoop(v.role, gains, v.loop.limits, v.profile.weight_n)
        return True
