"""``disturbances:``: the paper's disturbance presets (Eq. 67-68) and what a config changes of
them: the leader's force step and torque, the followers' pulses, wind, an unknown payload.

Keys::

    disturbances: {preset: nominal | increased | none,
                   leader_step:    {enabled: true, time_s: 50, amplitude_n, axes: xyz},
                   leader_torque:  {enabled: true, phase_s: 20, amplitude_nm, axes: xyz},
                   follower_pulse: {enabled: true, centers_s: [10, 60], width_s: 0.1,
                                    amplitude_m_s2, axes: xyz},
                   wind_enu_m_s: [0, 0, 0], mass_scale: 1, inertia_scale: 1,
                   recalibrated: false}

mass_scale and inertia_scale are an unknown payload: the vehicle is heavier (or lighter) than
its controllers are told, which keep the configured mass for their hover calibration, thrust
map and limits. recalibrated: true is the other case, a vehicle re-calibrated with its payload:
the controllers are told the true mass.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from quadlink.config.bounds import MAX_DURATION_S, MAX_EVENTS, is_time
from quadlink.config.node import Node, Vec3, show


class Preset(NamedTuple):
    step_n: float
    torque_nm: float
    pulse_m_s2: float


DISTURBANCE_PRESETS: dict[str, Preset] = {
    "nominal": Preset(step_n=2.0, torque_nm=0.6, pulse_m_s2=10.0),  # Eq. (67)
    "increased": Preset(step_n=3.0, torque_nm=0.8, pulse_m_s2=12.0),  # Eq. (68)
    "none": Preset(step_n=0.0, torque_nm=0.0, pulse_m_s2=0.0),
}

AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class DisturbanceConfig:
    preset: str
    step_enabled: bool
    step_time_s: float
    step_amplitude_n: float
    step_axes: Vec3
    torque_enabled: bool
    torque_phase_s: float
    torque_amplitude_nm: float
    torque_axes: Vec3
    pulse_enabled: bool
    pulse_centers_s: tuple[float, ...]
    pulse_width_s: float
    pulse_amplitude_m_s2: float
    pulse_axes: Vec3
    wind_enu_m_s: Vec3
    mass_scale: float
    inertia_scale: float
    recalibrated: bool = False

    def event_times(self) -> list[float]:
        """Disturbance onsets: the step and each pulse (the metrics' events)."""
        times: list[float] = []
        if self.step_enabled and self.step_amplitude_n != 0.0:
            times.append(self.step_time_s)
        if self.pulse_enabled and self.pulse_amplitude_m_s2 != 0.0:
            times.extend(self.pulse_centers_s)
        return sorted(set(times))

    def event_leads(self) -> list[float]:
        """For each event, how long before it its disturbance already acts [s]."""
        pulses = set(self.pulse_centers_s) if self.pulse_enabled and self.pulse_amplitude_m_s2 else set()
        return [3.0 * self.pulse_width_s if t in pulses else 0.0 for t in self.event_times()]


def read_disturbances(root: Node, preset_override: str | None = None) -> DisturbanceConfig:
    """``disturbances:``; preset_override: the command line's preset, over the file's."""
    node = root.child("disturbances")
    preset_name = node.choice("preset", "nominal", tuple(DISTURBANCE_PRESETS))
    if preset_override is not None:
        preset_name = preset_override
    p = DISTURBANCE_PRESETS[preset_name]
    step = node.child("leader_step")
    torque = node.child("leader_torque")
    pulse = node.child("follower_pulse")
    centers = pulse.listing(
        "centers_s",
        [10.0, 60.0],
        lambda v: len(v) <= MAX_EVENTS and all(is_time(x) for x in v),
        f"a list of at most {MAX_EVENTS} times in [0, {MAX_DURATION_S:g}] s",
    )
    cfg = DisturbanceConfig(
        preset=preset_name,
        step_enabled=step.boolean("enabled", True),
        step_time_s=step.number("time_s", 50.0, minimum=0.0),
        step_amplitude_n=step.number("amplitude_n", p.step_n),
        step_axes=_axes(step, "axes", "xyz"),
        torque_enabled=torque.boolean("enabled", True),
        torque_phase_s=torque.number("phase_s", 20.0),
        torque_amplitude_nm=torque.number("amplitude_nm", p.torque_nm),
        torque_axes=_axes(torque, "axes", "xyz"),
        pulse_enabled=pulse.boolean("enabled", True),
        pulse_centers_s=tuple(float(x) for x in centers),
        pulse_width_s=pulse.number("width_s", 0.1, positive=True),
        pulse_amplitude_m_s2=pulse.number("amplitude_m_s2", p.pulse_m_s2),
        pulse_axes=_axes(pulse, "axes", "xyz"),
        wind_enu_m_s=node.vector("wind_enu_m_s", (0.0, 0.0, 0.0)),
        mass_scale=node.number("mass_scale", 1.0, positive=True),
        inertia_scale=node.number("inertia_scale", 1.0, positive=True),
        recalibrated=node.boolean("recalibrated", False),
    )
    for sub in (step, torque, pulse):
        sub.finish()
    node.finish()
    return cfg


def _axes(node: Node, name: str, default: str) -> Vec3:
    """A mask of the axes given as letters (``xy``: x and y)."""
    value = node.raw(name, default)
    if (
        not isinstance(value, str)
        or not value
        or any(c not in AXES for c in value)
        or len(set(value)) != len(value)
    ):
        node.fail(
            node.key(name), f"expected a combination of the letters x, y, z (e.g. xy), got {show(value)}"
        )
    mask = [0.0, 0.0, 0.0]
    for c in value:
        mask[AXES[c]] = 1.0
    return (mask[0], mask[1], mask[2])
