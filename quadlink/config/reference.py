"""``reference:`` (the leader's trajectory) and ``formation:`` (the followers' slots, Eq. 65).

Keys::

    reference: {kind: line, start_enu_m: [0, 0, 0], velocity_enu_m_s: [0, 0, 0.1], yaw_deg: 0}
             | {kind: circle, center_enu_m: [0, 0, 1], radius_m: 2, period_s: 20, climb_rate_m_s: 0}
             | {kind: figure8, center_enu_m: [0, 0, 1], size_m: 3, period_s: 30}
             | {kind: waypoints, points_enu_m: [[x, y, z], ...], times_s: [t0, t1, ...]}
    formation: {kind: rotating_polygon, count: 6, radius_m: 6, rate_rad_s: 0.1, height_m: 0}
             | {kind: static, offsets_m: [[x, y, z], ...]}
"""

from __future__ import annotations

import itertools
import math

from quadlink.config.bounds import MAX_DURATION_S, MAX_FOLLOWERS, MAX_WAYPOINTS, is_time
from quadlink.config.node import Node, show
from quadlink.model.formation import Formation, RotatingPolygon, StaticOffsets
from quadlink.model.trajectory import Circle, Figure8, Line, Trajectory, Waypoints


def read_reference(root: Node) -> tuple[Trajectory, bool]:
    """(the leader's reference, whether it gives yaw_deg). Without yaw_deg its yaw is 0 (east)
    here; ``quadlink fly`` then holds the leader's heading at mission start instead
    (``Scenario.reference_yaw_given``)."""
    node = root.child("reference")
    kind = node.choice("kind", "line", ("line", "circle", "figure8", "waypoints"))
    yaw = math.radians(node.number("yaw_deg", 0.0))
    ref: Trajectory
    if kind == "line":
        ref = Line(
            node.vector("start_enu_m", (0.0, 0.0, 0.0)), node.vector("velocity_enu_m_s", (0.0, 0.0, 0.1)), yaw
        )
    elif kind == "circle":
        ref = Circle(
            node.vector("center_enu_m", (0.0, 0.0, 1.0)),
            node.number("radius_m", 2.0, positive=True),
            node.number("period_s", 20.0, positive=True),
            node.number("climb_rate_m_s", 0.0),
            yaw,
        )
    elif kind == "figure8":
        ref = Figure8(
            node.vector("center_enu_m", (0.0, 0.0, 1.0)),
            node.number("size_m", 3.0, positive=True),
            node.number("period_s", 30.0, positive=True),
            yaw,
        )
    else:
        ref = _waypoints(node, yaw)
    node.finish()
    return ref, node.has("yaw_deg")


def _waypoints(node: Node, yaw: float) -> Waypoints:
    points = node.vectors("points_enu_m", (2, MAX_WAYPOINTS), "points")
    n = len(points)
    times = node.listing(
        "times_s",
        None,
        lambda v: len(v) == n and all(is_time(x) for x in v),
        f"{n} times in [0, {MAX_DURATION_S:g}] s, one per point",
    )
    if any(b <= a for a, b in itertools.pairwise(times)):
        node.fail(node.key("times_s"), f"expected strictly increasing times, got {show(times)}")
    return Waypoints(points, tuple(float(x) for x in times), yaw)


def read_formation(root: Node) -> Formation:
    node = root.child("formation")
    kind = node.choice("kind", "rotating_polygon", ("rotating_polygon", "static"))
    form: Formation
    if kind == "rotating_polygon":
        form = RotatingPolygon(
            node.integer("count", 6, minimum=1, maximum=MAX_FOLLOWERS),
            node.number("radius_m", 6.0, positive=True),
            node.number("rate_rad_s", 0.1),
            node.number("height_m", 0.0),
        )
    else:
        form = StaticOffsets(node.vectors("offsets_m", (1, MAX_FOLLOWERS), "offsets"))
    node.finish()
    return form
