"""The scenario: one config file read into one validated ``Scenario`` (``load_scenario``).

A config is a set of sections, each read by its own module with the typed reader of
``quadlink.config.node``, so every problem is one ``QuadlinkError`` line naming the file, the key
path and what was expected, e.g.::

    configs/x.yaml: rates.outer_hz: expected a number > 0, got -5

The sections and their readers: ``gains`` (``config.gains``), ``rates``, ``output``
(``config.rates``), ``limits``, ``metrics`` (``config.limits``), ``airframe`` and the entries of
``vehicles`` (``config.vehicles``), ``reference``, ``formation`` (``config.reference``), the fleet's
places (``config.placement``), ``disturbances`` (``config.disturbances``), ``attitude``
(``config.attitude``), and what only ``quadlink fly`` reads (``config.flight``, ``config.embedded``,
``config.signing``, checked by ``config.flyable``). The names that moved there are importable from
here too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from quadlink.config.attitude import AttitudeConfig, read_attitude
from quadlink.config.bounds import (
    FLY_TICK_BYTES,
    MAX_DURATION_S,
    MAX_EVENTS,
    MAX_FOLLOWERS,
    MAX_OUTER_HZ,
    MAX_PLANT_HZ,
    MAX_RUN_BYTES,
    MAX_WAYPOINTS,
    SIM_RECORD_BYTES,
    SIM_TICK_BYTES,
    check_size,
    sim_bytes_per_s,
)
from quadlink.config.disturbances import (
    AXES,
    DISTURBANCE_PRESETS,
    DisturbanceConfig,
    Preset,
    read_disturbances,
)
from quadlink.config.embedded import SimConfig
from quadlink.config.flight import (
    MAX_STREAM_HZ,
    FlightConfig,
    key_file_path,
    read_flight,
    read_key_file,
    url_problem,
)
from quadlink.config.gains import AUTO, load_gains, read_gains
from quadlink.config.limits import LimitsConfig, MetricsConfig, read_limits, read_metrics
from quadlink.config.node import Node, Vec3
from quadlink.config.placement import read_fleet
from quadlink.config.rates import Rates, read_rates, read_record_hz
from quadlink.config.reference import read_formation, read_reference
from quadlink.config.vehicles import VEHICLE_NAME, AirframeConfig, VehicleConfig, read_airframe
from quadlink.config.yamlfile import read_yaml
from quadlink.control.gains import GainSet
from quadlink.errors import QuadlinkError
from quadlink.model.formation import Formation
from quadlink.model.trajectory import Trajectory

__all__ = [
    "AUTO",
    "AXES",
    "DISTURBANCE_PRESETS",
    "FLY_TICK_BYTES",
    "MAX_DURATION_S",
    "MAX_EVENTS",
    "MAX_FOLLOWERS",
    "MAX_OUTER_HZ",
    "MAX_PLANT_HZ",
    "MAX_RUN_BYTES",
    "MAX_STREAM_HZ",
    "MAX_WAYPOINTS",
    "SIM_RECORD_BYTES",
    "SIM_TICK_BYTES",
    "VEHICLE_NAME",
    "AirframeConfig",
    "AttitudeConfig",
    "DisturbanceConfig",
    "FlightConfig",
    "LimitsConfig",
    "MetricsConfig",
    "Preset",
    "Rates",
    "Scenario",
    "SimConfig",
    "Vec3",
    "VehicleConfig",
    "check_size",
    "key_file_path",
    "load_gains",
    "load_scenario",
    "read_flight",
    "read_key_file",
    "scenario_from_dict",
    "url_problem",
    "with_duration",
]


@dataclass(frozen=True)
class Scenario:
    source: str
    name: str
    duration_s: float
    controller: str  # rise | pd
    followers_model: str  # point-mass | quadrotor
    gains: GainSet
    gains_profile: str
    rates: Rates
    limits: LimitsConfig
    airframe: AirframeConfig
    reference: Trajectory
    formation: Formation
    vehicles: tuple[VehicleConfig, ...]
    disturbances: DisturbanceConfig
    record_hz: float
    metrics: MetricsConfig = field(default_factory=MetricsConfig)
    flight: FlightConfig = field(default_factory=FlightConfig)
    attitude: AttitudeConfig = field(default_factory=AttitudeConfig)
    gains_auto: bool = False  # gains: auto: derived per vehicle from its response (gain_rule)
    reference_yaw_given: bool = True  # False: fly holds the leader's heading at mission start

    @property
    def leaders(self) -> list[VehicleConfig]:
        return [v for v in self.vehicles if v.role == "leader"]

    @property
    def followers(self) -> list[VehicleConfig]:
        return [v for v in self.vehicles if v.role == "follower"]


def load_scenario(
    path: str | Path,
    *,
    controller: str | None = None,
    disturbance: str | None = None,
    followers: str | None = None,
    outer_hz: float | None = None,
) -> Scenario:
    """Read and validate a scenario file; keyword arguments override what it says."""
    data = read_yaml(path, "config")
    return scenario_from_dict(
        data,
        str(path),
        controller=controller,
        disturbance=disturbance,
        followers=followers,
        outer_hz=outer_hz,
    )


def scenario_from_dict(
    data: Any,
    source: str = "<config>",
    *,
    controller: str | None = None,
    disturbance: str | None = None,
    followers: str | None = None,
    outer_hz: float | None = None,
) -> Scenario:
    """A scenario from a config's data (source: its file, for the messages); the keyword
    arguments are the command line's, over what the data says."""
    root = Node(data, source, "")
    name = root.string("name", Path(source).stem[:64] or "scenario", max_len=64)
    duration = root.number("duration_s", 100.0, positive=True, maximum=MAX_DURATION_S)
    ctl = root.choice("controller", "rise", ("rise", "pd"))
    fol = root.choice("followers_model", "point-mass", ("point-mass", "quadrotor"))
    gains, profile = read_gains(root)
    rates = read_rates(root, outer_hz)
    limits = read_limits(root)
    airframe = read_airframe(root)
    reference, yaw_given = read_reference(root)
    formation = read_formation(root)
    vehicles = read_fleet(root, formation, reference)
    dist = read_disturbances(root, disturbance)
    record_hz = read_record_hz(root)
    check_size(source, "duration_s", duration, sim_bytes_per_s(rates.outer_hz, record_hz, len(vehicles)))
    metrics = read_metrics(root)
    flight = read_flight(root)
    attitude = read_attitude(root)
    if attitude.identify and flight.start != "takeoff":
        root.fail("attitude.identify", "expected flight.start: takeoff (the test flies from a hover)")
    root.finish()
    return Scenario(
        source=source,
        name=name,
        duration_s=duration,
        controller=controller or ctl,
        followers_model=followers or fol,
        gains=gains,
        gains_profile=profile,
        rates=rates,
        limits=limits,
        airframe=airframe,
        reference=reference,
        formation=formation,
        vehicles=vehicles,
        disturbances=dist,
        record_hz=record_hz,
        metrics=metrics,
        flight=flight,
        attitude=attitude,
        gains_auto=profile == AUTO or profile.startswith(f"{AUTO} "),
        reference_yaw_given=yaw_given,
    )


def with_duration(s: Scenario, duration_s: float, option: str = "--duration") -> Scenario:
    """The scenario with its duration replaced by a command-line value, checked as the
    file's would be."""
    if not (math.isfinite(duration_s) and 0.0 < duration_s <= MAX_DURATION_S):
        raise QuadlinkError(f"{option}: expected seconds in (0, {MAX_DURATION_S:g}], got {duration_s:g}")
    check_size(s.source, option, duration_s, sim_bytes_per_s(s.rates.outer_hz, s.record_hz, len(s.vehicles)))
    return replace(s, duration_s=duration_s)
