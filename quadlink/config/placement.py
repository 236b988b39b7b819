"""The fleet and where it starts: ``vehicles:`` as a list, or, without one, a leader at the
reference's start and a follower at each formation slot (Eq. 66). A listed vehicle without
``spawn_enu_m`` takes the same place: the leader the reference's start, each follower the next
free slot."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from quadlink.config.bounds import MAX_FOLLOWERS
from quadlink.config.node import Node, Vec3
from quadlink.config.vehicles import ROLES, VehicleConfig, read_name, read_vehicle
from quadlink.model.formation import Formation, slot_positions
from quadlink.model.trajectory import Trajectory


def read_fleet(root: Node, formation: Formation, reference: Trajectory) -> tuple[VehicleConfig, ...]:
    """The fleet: one leader at the reference's start, followers at their slots (Eq. 66)
    unless the config places them."""
    leader_spawn, slots = spawn_places(formation, reference)
    if root.raw("vehicles") is None:
        fleet = [VehicleConfig("leader", "leader", leader_spawn)]
        fleet += [VehicleConfig(f"follower{i + 1}", "follower", p) for i, p in enumerate(slots)]
        return tuple(fleet)
    nodes = _entries(root, formation.count)
    vehicles: list[VehicleConfig] = []
    free_slots = iter(slots)
    for i, node in enumerate(nodes):
        name = read_name(node, f"vehicle{i}")
        role = node.choice("role", "follower", ROLES)
        default = leader_spawn if role == "leader" else next(free_slots)
        vehicles.append(read_vehicle(node, name, role, node.vector("spawn_enu_m", default)))
        node.finish()
    _check_names(root, vehicles)
    return tuple(vehicles)


def spawn_places(formation: Formation, reference: Trajectory) -> tuple[Vec3, list[Vec3]]:
    """(the leader's place, the followers' slots) at t = 0."""
    ref0 = reference(np.array([0.0]))
    slots = slot_positions(formation, ref0.pos[0], float(ref0.yaw[0]))
    return _vec(ref0.pos[0]), [_vec(p) for p in slots]


def _entries(root: Node, n_followers: int) -> list[Node]:
    """A node per vehicle: each a mapping with a role, one leader, a follower per slot."""
    raw = root.listing(
        "vehicles",
        None,
        lambda v: 1 <= len(v) <= MAX_FOLLOWERS + 1,
        f"a list of 1 to {MAX_FOLLOWERS + 1} vehicles",
    )
    nodes: list[Node] = []
    roles: list[str] = []
    for i, item in enumerate(raw):
        nodes.append(root.entry("vehicles", i, item, "a mapping with name, role, spawn_enu_m"))
        roles.append(nodes[-1].choice("role", "follower", ROLES))
    if roles.count("leader") != 1:
        root.fail("vehicles", "expected exactly one vehicle with role: leader")
    if roles.count("follower") != n_followers:
        root.fail(
            "vehicles",
            f"expected {n_followers} followers (one per formation slot), got {roles.count('follower')}",
        )
    return nodes


def _check_names(root: Node, vehicles: list[VehicleConfig]) -> None:
    first: dict[str, int] = {}
    for i, v in enumerate(vehicles):
        if v.name in first:
            root.fail(
                f"vehicles[{i}].name",
                f"expected a name no other vehicle has, got {v.name!r} (also vehicles[{first[v.name]}])",
            )
        first[v.name] = i


def _vec(x: NDArray[np.float64]) -> Vec3:
    return (float(x[0]), float(x[1]), float(x[2]))
