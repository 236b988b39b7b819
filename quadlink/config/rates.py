"""``rates:`` (the outer loops', the attitude loop's and the plant's) and ``output.record_hz``.

Keys::

    rates:  {outer_hz: 50, attitude_hz: 1000, plant_hz: 1000}  # both loops divide plant_hz
    output: {record_hz: 200}
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from quadlink.config.bounds import MAX_OUTER_HZ, MAX_PLANT_HZ
from quadlink.config.node import Node
from quadlink.errors import QuadlinkError


@dataclass(frozen=True)
class Rates:
    outer_hz: float
    attitude_hz: float
    plant_hz: float


def read_rates(root: Node, outer_override: float | None = None) -> Rates:
    """``rates:``; outer_override: the command line's ``--rate``, checked as the file's is."""
    node = root.child("rates")
    rates = Rates(
        outer_hz=node.number("outer_hz", 50.0, positive=True, maximum=MAX_OUTER_HZ),
        attitude_hz=node.number("attitude_hz", 1000.0, positive=True, maximum=MAX_PLANT_HZ),
        plant_hz=node.number("plant_hz", 1000.0, positive=True, maximum=MAX_PLANT_HZ),
    )
    node.finish()
    if outer_override is not None:
        if not (math.isfinite(outer_override) and 0 < outer_override <= MAX_OUTER_HZ):
            raise QuadlinkError(
                f"--rate: expected a rate in (0, {MAX_OUTER_HZ:g}] Hz, got {outer_override:g}"
            )
        rates = Rates(outer_override, rates.attitude_hz, rates.plant_hz)
    for name, hz in (("outer_hz", rates.outer_hz), ("attitude_hz", rates.attitude_hz)):
        ratio = rates.plant_hz / hz
        if hz > rates.plant_hz or abs(ratio - round(ratio)) > 1e-9:
            msg = f"expected a rate that divides plant_hz ({rates.plant_hz:g} Hz) evenly, got {hz:g}"
            if name == "outer_hz" and outer_override is not None:
                raise QuadlinkError(f"--rate: {msg}")
            node.fail(node.key(name), msg)
    return rates


def read_record_hz(root: Node) -> float:
    """``output.record_hz``: how often ``quadlink sim`` records the states."""
    out = root.child("output")
    record_hz = out.number("record_hz", 200.0, positive=True, maximum=MAX_PLANT_HZ)
    out.finish()
    return record_hz
