"""``attitude:``: who tracks the attitude setpoints, and the responses the gain rule assumes
(``quadlink.control.gain_rule``); and the response model that a vehicle's own
``attitude_model`` is given in.

Keys::

    attitude: autopilot | companion
            | {loop: autopilot | companion, identify: false, loop_delay_s: null,
               model: {dead_time_s, time_constant_s}, thrust_model: {dead_time_s, time_constant_s}}
"""

from __future__ import annotations

from dataclasses import dataclass

from quadlink.config.node import Node
from quadlink.control.gain_rule import DEFAULT_RESPONSES, ResponseModel, VehicleResponse

LOOPS = ("autopilot", "companion")


@dataclass(frozen=True)
class AttitudeConfig:
    """Who tracks the attitude setpoints, and how fast (``quadlink.control.gain_rule``).

    loop: ``autopilot`` (PX4's or ArduPilot's own attitude controller; sitl_mock flies its
    personality's) or ``companion`` (the paper's attitude RISE beside the vehicle).
    model / thrust_model: the response of roll, pitch and of thrust (``None``: the defaults
    for the vehicle's autopilot, ``gain_rule.DEFAULT_RESPONSES``); identify: measure the
    attitude response in flight after the take-off; loop_delay_s: the link delay the gain
    rule assumes (``None``: what TIMESYNC measures before the mission).
    """

    loop: str = "autopilot"
    model: ResponseModel | None = None
    thrust_model: ResponseModel | None = None
    identify: bool = False
    loop_delay_s: float | None = None

    def response(self, autopilot: str, per_vehicle: ResponseModel | None = None) -> VehicleResponse:
        base = DEFAULT_RESPONSES["companion" if self.loop == "companion" else autopilot]
        return VehicleResponse(per_vehicle or self.model or base.attitude, self.thrust_model or base.thrust)


def read_attitude(root: Node) -> AttitudeConfig:
    given = root.name_or_child("attitude", None, LOOPS, "autopilot, companion or a mapping with loop:")
    if isinstance(given, str):
        return AttitudeConfig(loop=given)
    node = given
    delay = node.optional_number("loop_delay_s", minimum=0.0)
    cfg = AttitudeConfig(
        loop=node.choice("loop", "autopilot", LOOPS),
        model=read_response(node, "model"),
        thrust_model=read_response(node, "thrust_model"),
        identify=node.boolean("identify", False),
        loop_delay_s=delay,
    )
    node.finish()
    return cfg


def read_response(node: Node, name: str) -> ResponseModel | None:
    """{dead_time_s, time_constant_s} [s], or None when not given."""
    if not node.has(name):
        return None
    m = node.child(name)
    dead = m.number("dead_time_s", minimum=0.0)
    tau = m.number("time_constant_s", minimum=0.0)
    if dead > 1.0 or tau > 2.0:
        m.fail(m.path, f"expected dead_time_s <= 1 s and time_constant_s <= 2 s, got {dead:g}, {tau:g}")
    m.finish()
    return ResponseModel(dead, tau)
