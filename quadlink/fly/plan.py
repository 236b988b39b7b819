"""The mission planned from where the vehicles are at its start (``quadlink.model.mission``): the
leader's reference turned to its heading, and every vehicle's join path."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from quadlink.config.scenario import Scenario
from quadlink.model.mission import Heading, Join, MissionReference, plan_join

from ..control.follower import formation_error
from .control import Kinematics

Array = NDArray[np.float64]

SAME_HEADING_RAD = math.radians(0.5)  # a configured yaw this close is flown as configured


@dataclass(frozen=True)
class MissionPlan:
    """reference: the leader's, its join included; joins: the followers', by formation slot;
    frame_yaw_rad: the yaw the slots are laid out by (Eq. 53-55's heading frame): the
    configured yaw, or without one the leader's heading at mission start. The slots do not
    turn with the leader's start turn: a follower standing where the config puts it stays."""

    reference: MissionReference
    joins: tuple[Join, ...] = field(default_factory=tuple)
    frame_yaw_rad: float = 0.0

    @property
    def join_s(self) -> float:
        """When the last vehicle is in its place [s of mission time]."""
        return max([self.reference.join.duration_s, *(j.duration_s for j in self.joins)], default=0.0)

    def follower_join(self, slot: int) -> Join:
        return self.joins[slot] if slot < len(self.joins) else Join()

    def vehicle_join(self, index: int) -> Join:
        """The join of the flight's vehicle index: the leader's (0), else its slot's."""
        if index == 0:
            return self.reference.join
        return self.follower_join(index - 1)


def ref_shift(s: Scenario) -> Array:
    """What the leader's reference is raised by [m]: a take-off start flies it at the take-off
    altitude."""
    if s.flight.start == "takeoff":
        return np.array([0.0, 0.0, s.flight.takeoff_altitude_m])
    return np.zeros(3)


def heading(s: Scenario, leader_yaw: float) -> Heading | None:
    """None: the configured reference's own yaw (the leader already faces it). Otherwise the
    leader's heading held, or turned to the configured yaw at flight.yaw_rate_deg_s."""
    rate = math.radians(s.flight.yaw_rate_deg_s)
    if not s.reference_yaw_given:
        return Heading(leader_yaw, None, rate)
    target = float(s.reference(np.array([0.0])).yaw[0])
    turn = (target - leader_yaw + math.pi) % (2.0 * math.pi) - math.pi
    if abs(turn) < SAME_HEADING_RAD:
        return None
    return Heading(leader_yaw, target, rate)


def plan_mission(
    s: Scenario,
    ref_shift: Array,
    leader_yaw: float,
    leader: Kinematics | None = None,
    followers: list[Kinematics | None] | None = None,
) -> MissionPlan:
    """The plan from the vehicles' states at mission start (world ENU; None: no joins, as
    before the mission, for the pre-flight checks). followers is by formation slot. Each
    join takes away the error and its rate that the laws would otherwise see as a step: the
    leader's against its reference, a follower's formation error (Eq. 53-55) against the
    leader as it is."""
    f = s.flight
    head = heading(s, leader_yaw)
    base = MissionReference(s.reference, head)
    frame = float(s.reference(np.array([0.0])).yaw[0]) if s.reference_yaw_given else leader_yaw
    if leader is None:
        return MissionPlan(base, (), frame)
    start = base(np.array([0.0]))

    def join(err: Array, err_rate: Array) -> Join:
        return plan_join(-err, f.join_speed_m_s, f.join_accel_m_s2, f.join_min_m, -err_rate, f.join_min_m_s)

    leader_join = join(start.pos[0] + ref_shift - leader.pos, start.vel[0] - leader.vel)
    d, dd = s.formation.offsets(np.array([0.0]))
    joins = []
    for slot, k in enumerate(followers or []):
        if k is None:
            joins.append(Join())
            continue
        e, e_dot = formation_error(
            leader.pos.reshape(1, 3),
            leader.vel.reshape(1, 3),
            np.array([frame]),
            np.array([0.0]),
            d[0, slot].reshape(1, 3),
            dd[0, slot].reshape(1, 3),
            k.pos.reshape(1, 3),
            k.vel.reshape(1, 3),
        )
        joins.append(join(e[0], e_dot[0]))
    return MissionPlan(MissionReference(s.reference, head, leader_join), tuple(joins), frame)


def plan_lines(plan: MissionPlan, names: list[str]) -> list[str]:
    """The plan in words: the leader's heading, and each vehicle's join (names: by the flight's
    vehicle index, the leader first)."""
    out = []
    head = plan.reference.heading
    if head is not None:
        to = "held" if head.end_rad is None else f"turning to {math.degrees(head.end_rad):.0f} deg"
        out.append(f"  mission heading: {math.degrees(head.start_rad):.0f} deg (ENU yaw, the leader's), {to}")
    for index, name in enumerate(names):
        j = plan.vehicle_join(index)
        if j.duration_s > 0.0:
            gap, speed = float(np.linalg.norm(j.offset_enu_m)), float(np.linalg.norm(j.rate_enu_m_s))
            out.append(
                f"  {name}: joins its place from {gap:.2f} m and {speed:.2f} m/s off it "
                f"in {j.duration_s:.1f} s"
            )
    return out
