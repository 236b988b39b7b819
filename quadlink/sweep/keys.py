"""What a sweep may vary, and how a sample's values become a scenario and a variation.

Two kinds of key:

- **fleet keys** (the table ``FLEET_KEYS``): a payload, wind, the paper's disturbance
  amplitudes. They differ from copy to copy of the fleet inside one engine run
  (``quadlink.sim.runner.Variation``), so samples that differ only in them fly side by side.
- **config keys**: any numeric key of the scenario file by its dotted path, e.g.
  ``gains.position.ks`` (all three axes) or ``gains.position.ks[2]`` (one), ``limits.max_tilt_deg``,
  ``rates.outer_hz``. A sample changes the file's data and the scenario is read again, with the
  file's own checks; samples with the same config values share a run.

- **link keys** (``LINK_KEYS``): the link as fly meets it (``quadlink.sim.link``), shared by the
  samples of a batch.

A key the engine does not model is refused by name rather than silently ignored.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from quadlink.config.scenario import Scenario, scenario_from_dict
from quadlink.control.gains import GainSet
from quadlink.errors import QuadlinkError
from quadlink.model.frames import wind_enu_from_bearing
from quadlink.sim.batch import LinkModel
from quadlink.sim.runner import Variation


@dataclass(frozen=True)
class FleetKey:
    unit: str
    minimum: float
    maximum: float
    help: str


FLEET_KEYS: dict[str, FleetKey] = {
    "payload": FleetKey("x", 0.1, 10.0, "unknown payload: mass and inertia times this"),
    "mass_scale": FleetKey("x", 0.1, 10.0, "unknown payload: mass times this (inertia as configured)"),
    "inertia_scale": FleetKey("x", 0.1, 10.0, "inertia times this"),
    "wind_speed_m_s": FleetKey("m/s", 0.0, 50.0, "steady wind speed, from wind_from_deg"),
    "wind_from_deg": FleetKey(
        "deg", -360.0, 360.0, "where the wind comes from, clockwise from north (270: west)"
    ),
    "step_n": FleetKey("N", -100.0, 100.0, "the leader's force step d_xi (Eq. 67: 2 N)"),
    "torque_nm": FleetKey("N m", -10.0, 10.0, "the leader's torque d_eta amplitude (Eq. 67: 0.6 N m)"),
    "pulse_m_s2": FleetKey("m/s^2", -100.0, 100.0, "the followers' pulse d_F amplitude (Eq. 67: 10 m/s^2)"),
    "disturbance_scale": FleetKey("x", 0.0, 10.0, "all three disturbance amplitudes times this"),
    # an autopilot's attitude loop as its measured response (DESIGN.md s6, quadlink characterize)
    "dead_time_s": FleetKey("s", 0.0, 1.0, "roll, pitch and yaw response: dead time"),
    "time_constant_s": FleetKey("s", 0.0, 2.0, "roll, pitch and yaw response: time constant"),
    "thrust_dead_time_s": FleetKey("s", 0.0, 1.0, "thrust response: dead time"),
    "thrust_time_constant_s": FleetKey("s", 0.0, 2.0, "thrust response: time constant"),
}
RESPONSE_KEYS = ("dead_time_s", "time_constant_s", "thrust_dead_time_s", "thrust_time_constant_s")
DEFAULT_WIND_FROM_DEG = 270.0  # a west wind: it blows towards +x (east)

# The link as fly meets it (``quadlink.sim.link``; sitl_mock's faults delay=, jitter=, loss=):
# shared by the samples of a batch.
LINK_KEYS: dict[str, FleetKey] = {
    "delay_s": FleetKey("s", 0.0, 0.5, "link delay one way, each direction (the loop: twice it)"),
    "delay_up_s": FleetKey("s", 0.0, 0.5, "link delay vehicle -> flight side (over delay_s)"),
    "delay_down_s": FleetKey("s", 0.0, 0.5, "link delay flight side -> vehicle (over delay_s)"),
    "jitter_s": FleetKey("s", 0.0, 0.25, "link jitter, uniform +- around the delay"),
    "loss": FleetKey("", 0.0, 0.9, "packet loss each way"),
}

NOT_MODELLED: dict[str, str] = {}  # keys a user may expect that no engine models yet

_PATH = re.compile(r"^[a-z_][a-z0-9_]*(\.[a-z_][a-z0-9_]*)+(\[[0-2]\])?$")


def check_key(key: str, source: str) -> None:
    """Refuse a key that is neither a fleet key nor a config path, in one line."""
    if key in FLEET_KEYS or key in LINK_KEYS or _PATH.match(key):
        return
    if key in NOT_MODELLED:
        raise QuadlinkError(
            f"{source}: {key} ({NOT_MODELLED[key]}): the in-process engine does not model it yet; "
            "fly such a study with quadlink fly over sitl_mock"
        )
    known = ", ".join([*FLEET_KEYS, *LINK_KEYS])
    raise QuadlinkError(
        f"{source}: unknown key {key!r}: expected one of {known}, or a config path such as gains.position.ks"
    )


def link_of(part: tuple[tuple[str, float], ...], s: Scenario) -> LinkModel | None:
    """The link a batch flies, None when its samples vary no link key (no link at all); over
    the config's embedded sitl_mock in lockstep, that simulator's link (``sim.link``)."""
    given = {k: v for k, v in part if k in LINK_KEYS}
    if not given:
        return None
    d = given.get("delay_s", 0.0)
    sim = s.flight.sim
    return LinkModel(
        up_s=given.get("delay_up_s", d),
        down_s=given.get("delay_down_s", d),
        jitter_s=given.get("jitter_s", 0.0),
        loss=given.get("loss", 0.0),
        lockstep=sim is not None and sim.lockstep,
    )


def variation_of(values: Mapping[str, float], link_seed: int = 0) -> Variation:
    """The fleet keys of one sample as a variation (other keys are ignored here)."""
    wind = wind_enu_from_bearing(
        values.get("wind_speed_m_s", 0.0), values.get("wind_from_deg", DEFAULT_WIND_FROM_DEG)
    )
    payload = values.get("payload", 1.0)
    return Variation(
        mass_scale=payload * values.get("mass_scale", 1.0),
        wind_enu_m_s=wind,
        disturbance_scale=values.get("disturbance_scale", 1.0),
        inertia_scale=payload * values.get("inertia_scale", 1.0),
        step_n=values.get("step_n"),
        torque_nm=values.get("torque_nm"),
        pulse_m_s2=values.get("pulse_m_s2"),
        link_seed=link_seed,
        dead_time_s=values.get("dead_time_s"),
        time_constant_s=values.get("time_constant_s"),
        thrust_dead_time_s=values.get("thrust_dead_time_s"),
        thrust_time_constant_s=values.get("thrust_time_constant_s"),
    )


def config_part(values: Mapping[str, float]) -> tuple[tuple[str, float], ...]:
    """The sample's config keys, sorted: samples with the same part share a scenario."""
    return tuple(sorted((k, float(v)) for k, v in values.items() if k not in FLEET_KEYS))


def _gains_mapping(g: GainSet, profile: str) -> dict[str, Any]:
    """The gains a scenario flies, written out as a config's ``gains:`` mapping."""

    def v(a: Any) -> list[float]:
        return [float(x) for x in a]

    return {
        "profile": profile,
        "td_r": float(g.td_r),
        "position": {
            "lambda": v(g.position.lam), "sigma": v(g.position.sigma),
            "ks": v(g.position.ks), "beta": v(g.position.beta),
        },
        "attitude": {
            "gamma": v(g.attitude.lam), "delta": v(g.attitude.sigma),
            "ks": v(g.attitude.ks), "beta": v(g.attitude.beta),
        },
        "formation": {
            "mu": v(g.formation.mu), "k": v(g.formation.k), "c": v(g.formation.c),
            "eps": v(g.formation.eps), "adapt": v(g.formation.adapt),
        },
        "pd": {
            "position": {"kp": v(g.pd_position.kp), "kd": v(g.pd_position.kd)},
            "attitude": {"kp": v(g.pd_attitude.kp), "kd": v(g.pd_attitude.kd)},
            "formation": {"kp": v(g.pd_formation.kp), "kd": v(g.pd_formation.kd)},
        },
    }  # fmt: skip


def set_key(data: dict[str, Any], path: str, value: float) -> None:
    index = None
    if path.endswith("]"):
        path, index = path[:-3], int(path[-2])
    *parents, leaf = path.split(".")
    node = data
    for p in parents:
        if node.get(p) is None:
            node[p] = {}
        if not isinstance(node[p], dict):
            raise QuadlinkError(f"sweep key {path}: {p} is not a mapping in the config")
        node = node[p]
    old = node.get(leaf)
    if index is not None:
        if not (isinstance(old, list) and len(old) == 3):
            raise QuadlinkError(f"sweep key {path}[{index}]: the config's {leaf} is not a list of 3")
        old[index] = value
    elif isinstance(old, list) and len(old) == 3:
        node[leaf] = [value, value, value]
    else:
        node[leaf] = value


def data_with(
    base_data: dict[str, Any], base: Scenario, part: tuple[tuple[str, float], ...]
) -> dict[str, Any]:
    """A copy of the config's data with a sample's config keys set (link keys are not config)."""
    data = copy.deepcopy(base_data)
    if any(k.startswith("gains.") for k, _ in part):
        label = base.gains_profile.split(" ")[0]
        data["gains"] = _gains_mapping(
            base.gains, label if label in ("paper", "real-link", "auto") else "paper"
        )
    for key, value in part:
        if key not in LINK_KEYS:
            set_key(data, key, value)
    return data


def scenario_for(
    base_data: dict[str, Any],
    base: Scenario,
    part: tuple[tuple[str, float], ...],
    overrides: Mapping[str, Any],
) -> Scenario:
    """The base scenario with a sample's config keys set (checked as the file would be)."""
    if not [k for k, _ in part if k not in LINK_KEYS]:
        return base
    data = data_with(base_data, base, part)
    return scenario_from_dict(
        data, f"{base.source} with {', '.join(f'{k}={v:g}' for k, v in part)}", **overrides
    )
