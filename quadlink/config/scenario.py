"""Scenario configuration: YAML -> typed, validated objects.

Every problem is a ``QuadlinkError`` whose one-line message names the file, the key path and
what was expected, e.g.::

    configs/x.yaml: rates.outer_hz: expected a number > 0, got -5
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from quadlink.config.flight import (
    MAX_STREAM_HZ,
    FlightConfig,
    key_file_path,
    read_flight,
    read_key_file,
    url_problem,
)
from quadlink.config.node import Node as _Node
from quadlink.config.node import show as _show
from quadlink.config.node import vec3 as _vec3
from quadlink.control.gain_rule import DEFAULT_RESPONSES, ResponseModel, VehicleResponse
from quadlink.control.gains import PROFILES, GainSet
from quadlink.control.ismc import IsmcGains
from quadlink.control.pd import PdGains
from quadlink.control.rise import RiseGains
from quadlink.errors import QuadlinkError
from quadlink.model.formation import Formation, RotatingPolygon, StaticOffsets, slot_positions
from quadlink.model.trajectory import Circle, Figure8, Line, Trajectory, Waypoints
from quadlink.plant.dynamics import Airframe

from .yamlfile import read_yaml

Vec3 = tuple[float, float, float]
Array = NDArray[np.float64]

# Bounds on what a file may ask for: each value that sets how much is computed or kept.
MAX_DURATION_S = 86_400.0  # a day
MAX_OUTER_HZ = 1_000.0  # DESIGN.md s6: the outer loops gain nothing above 1 kHz
MAX_PLANT_HZ = 20_000.0  # ten times the rate the attitude RISE needs
MAX_FOLLOWERS = 254  # with the leader, every MAVLink system id 1-255
MAX_WAYPOINTS = 10_000
MAX_EVENTS = 1_000  # disturbance pulses
# What a run keeps in memory grows with vehicles x duration x rate: sim about 48 bytes per
# vehicle and outer tick (the reference and slot tables) plus 256 per vehicle and record
# (the states), fly about 500 per vehicle and tick (its tracks). A run that would keep more
# than MAX_RUN_BYTES is refused before it starts (7 vehicles: sim at 1 kHz about 80 minutes,
# fly at 50 Hz about 6 hours).
MAX_RUN_BYTES = 4e9
SIM_TICK_BYTES, SIM_RECORD_BYTES, FLY_TICK_BYTES = 48.0, 256.0, 500.0
# A vehicle's name goes into the log's vehicle table, one 50-byte STATUSTEXT
# ("ql vehicle 254 NAME follower sysid 255"): 16 characters is what always fits, and
# replay splits that record on spaces.
VEHICLE_NAME = re.compile(r"[A-Za-z0-9_.-]{1,16}")


# ----------------------------------------------------------------------------- the objects


@dataclass(frozen=True)
class Rates:
    outer_hz: float
    attitude_hz: float
    plant_hz: float


@dataclass(frozen=True)
class LimitsConfig:
    max_tilt_rad: float  # pi/2 at most: thrust is never commanded pointing down
    thrust_min_weight: float  # multiples of the vehicle's hover thrust (m g)
    thrust_max_weight: float
    geofence_min_enu_m: Vec3 | None = None  # world box a setpoint may not leave (fly)
    geofence_max_enu_m: Vec3 | None = None
    min_separation_m: float = 1.0  # closest two vehicles may come (fly)
    # fly's verdict: an error above its tolerance for longer than tolerance_time_s is an event
    leader_tolerance_m: float = 0.5
    formation_tolerance_m: float = 0.5
    tolerance_time_s: float = 3.0
    tilt_limit_share: float = 0.05  # of the steady phase at the tilt limit: oscillating
    # fly's divergence watch: beyond any of these while flying our setpoints, a vehicle is held, then landed
    max_error_m: float = 10.0
    max_speed_m_s: float = 15.0
    max_altitude_m: float | None = None  # None: the geofence's top, else 120 m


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


_PAPER_AIRFRAME = Airframe()  # the config's defaults are the plant's: the paper's vehicle


@dataclass(frozen=True)
class AirframeConfig:
    mass_kg: float = _PAPER_AIRFRAME.mass
    inertia_kg_m2: Vec3 = _PAPER_AIRFRAME.inertia
    drag_linear_n_s_m: Vec3 = _PAPER_AIRFRAME.drag_linear
    drag_angular_n_m_s: Vec3 = _PAPER_AIRFRAME.drag_angular
    arm_m: float = _PAPER_AIRFRAME.arm
    torque_coeff: float = _PAPER_AIRFRAME.torque_coeff
    thrust_coeff: float = _PAPER_AIRFRAME.thrust_coeff
    rotor_speed_max_rad_s: float = _PAPER_AIRFRAME.rotor_speed_max
    rotors_reversible: bool = _PAPER_AIRFRAME.reversible
    airmode: bool = _PAPER_AIRFRAME.airmode


@dataclass(frozen=True)
class VehicleConfig:
    name: str
    role: str  # leader | follower
    spawn_enu_m: Vec3
    url: str | None = None  # pymavlink URL (fly); generated with sim: embedded
    autopilot: str = "auto"  # auto | px4 | ardupilot
    hover_throttle: float | None = None  # None: read MPC_THR_HOVER / MOT_THST_HOVER
    origin_enu_m: Vec3 | None = None  # world position of its local origin (world.frame: offsets)
    sysid: int | None = None  # None: whichever autopilot answers on the link
    attitude_model: ResponseModel | None = None  # its own response (characterize), over attitude.model
    signing_key_file: str | None = None  # its own signing key, over links.signing.key_file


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


@dataclass(frozen=True)
class MetricsConfig:
    settle_threshold_m: float = 0.01
    steady_window_s: float = 10.0
    diverge_error_m: float = 100.0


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


# ----------------------------------------------------------------------------- readers

AXES = {"x": 0, "y": 1, "z": 2}


def _axes(node: _Node, name: str, default: str) -> Vec3:
    value = node.raw(name, default)
    if (
        not isinstance(value, str)
        or not value
        or any(c not in AXES for c in value)
        or len(set(value)) != len(value)
    ):
        node.fail(
            node.key(name), f"expected a combination of the letters x, y, z (e.g. xy), got {_show(value)}"
        )
    mask = [0.0, 0.0, 0.0]
    for c in value:
        mask[AXES[c]] = 1.0
    return (mask[0], mask[1], mask[2])


def _rise_gains(node: _Node, base: RiseGains, names: tuple[str, str]) -> RiseGains:
    lam = node.vector(names[0], tuple(base.lam), minimum=0.0)  # type: ignore[arg-type]
    sig = node.vector(names[1], tuple(base.sigma), minimum=0.0)  # type: ignore[arg-type]
    for key, vec in ((names[0], lam), (names[1], sig)):
        if not all(x > 0.5 for x in vec):
            node.fail(
                node.key(key), f"expected 3 numbers > 0.5 (the RISE stability condition), got {list(vec)}"
            )
    ks = node.vector("ks", tuple(base.ks), positive=True)  # type: ignore[arg-type]
    beta = node.vector("beta", tuple(base.beta), minimum=0.0)  # type: ignore[arg-type]
    node.finish()
    return RiseGains(lam=np.array(lam), sigma=np.array(sig), ks=np.array(ks), beta=np.array(beta))


AUTO = "auto"  # gains derived per vehicle from its response (quadlink.control.gain_rule)


def _gains(root: _Node) -> tuple[GainSet, str]:
    """(gains, label): a profile, ``auto`` (the paper's, to be slowed per vehicle) or a
    mapping that edits one; ``profile: auto`` edits the shape the rule then slows down."""
    value = root.raw("gains", "paper")
    names = (*PROFILES, AUTO)
    if isinstance(value, str):
        if value not in names:
            root.fail(
                "gains", f"expected a profile name ({', '.join(names)}) or a mapping, got {_show(value)}"
            )
        return PROFILES.get(value, PROFILES["paper"]), value
    node = root.child("gains")
    profile = node.choice("profile", "paper", names)
    base = PROFILES.get(profile, PROFILES["paper"])
    position = (
        _rise_gains(node.child("position"), base.position, ("lambda", "sigma"))
        if node.has("position")
        else base.position
    )
    attitude = (
        _rise_gains(node.child("attitude"), base.attitude, ("gamma", "delta"))
        if node.has("attitude")
        else base.attitude
    )
    formation = base.formation
    if node.has("formation"):
        f = node.child("formation")
        formation = IsmcGains(
            mu=np.array(f.vector("mu", tuple(base.formation.mu), positive=True)),  # type: ignore[arg-type]
            k=np.array(f.vector("k", tuple(base.formation.k), positive=True)),  # type: ignore[arg-type]
            c=np.array(f.vector("c", tuple(base.formation.c), minimum=0.0)),  # type: ignore[arg-type]
            eps=np.array(f.vector("eps", tuple(base.formation.eps), minimum=0.0)),  # type: ignore[arg-type]
            adapt=np.array(f.vector("adapt", tuple(base.formation.adapt), positive=True)),  # type: ignore[arg-type]
        )
        f.finish()
    pd = {"position": base.pd_position, "attitude": base.pd_attitude, "formation": base.pd_formation}
    if node.has("pd"):
        p = node.child("pd")
        for loop in tuple(pd):
            if p.has(loop):
                q = p.child(loop)
                pd[loop] = PdGains(
                    kp=np.array(q.vector("kp", tuple(pd[loop].kp), minimum=0.0)),  # type: ignore[arg-type]
                    kd=np.array(q.vector("kd", tuple(pd[loop].kd), minimum=0.0)),  # type: ignore[arg-type]
                )
                q.finish()
        p.finish()
    td_r = node.number("td_r", base.td_r, positive=True)
    node.finish()
    gains = GainSet(position, attitude, formation, td_r, pd["position"], pd["attitude"], pd["formation"])
    return gains, f"{profile} (edited)"


def _reference(node: _Node) -> Trajectory:
    """The leader's reference. Without yaw_deg its yaw is 0 (east) here; ``quadlink fly``
    then holds the leader's heading at mission start instead (``Scenario.reference_yaw_given``)."""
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
        pts = node.raw("points_enu_m")
        times = node.raw("times_s")
        if not isinstance(pts, list) or not 2 <= len(pts) <= MAX_WAYPOINTS:
            node.fail(
                node.key("points_enu_m"),
                f"expected a list of 2 to {MAX_WAYPOINTS} points [x, y, z], got {_show(pts)}",
            )
        points = tuple(_vec3(p, node, f"{node.key('points_enu_m')}[{i}]") for i, p in enumerate(pts))
        if not isinstance(times, list) or len(times) != len(points) or not all(_time(x) for x in times):
            node.fail(
                node.key("times_s"),
                f"expected {len(points)} times in [0, {MAX_DURATION_S:g}] s, one per point, "
                f"got {_show(times)}",
            )
        if any(b <= a for a, b in itertools.pairwise(times)):
            node.fail(node.key("times_s"), f"expected strictly increasing times, got {_show(times)}")
        ref = Waypoints(points, tuple(float(x) for x in times), yaw)
    node.finish()
    return ref


def _time(x: Any) -> bool:
    """Whether x is a time a mission can have [s]."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and 0.0 <= x <= MAX_DURATION_S


def _formation(node: _Node) -> Formation:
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
        pts = node.raw("offsets_m")
        if not isinstance(pts, list) or not 1 <= len(pts) <= MAX_FOLLOWERS:
            node.fail(
                node.key("offsets_m"),
                f"expected a list of 1 to {MAX_FOLLOWERS} offsets [x, y, z], got {_show(pts)}",
            )
        form = StaticOffsets(
            tuple(_vec3(p, node, f"{node.key('offsets_m')}[{i}]") for i, p in enumerate(pts))
        )
    node.finish()
    return form


def _airframe(node: _Node) -> AirframeConfig:
    d = AirframeConfig()
    a = AirframeConfig(
        mass_kg=node.number("mass_kg", d.mass_kg, positive=True),
        inertia_kg_m2=node.vector("inertia_kg_m2", d.inertia_kg_m2, positive=True),
        drag_linear_n_s_m=node.vector("drag_linear_n_s_m", d.drag_linear_n_s_m, minimum=0.0),
        drag_angular_n_m_s=node.vector("drag_angular_n_m_s", d.drag_angular_n_m_s, minimum=0.0),
        arm_m=node.number("arm_m", d.arm_m, positive=True),
        torque_coeff=node.number("torque_coeff", d.torque_coeff, positive=True),
        thrust_coeff=node.number("thrust_coeff", d.thrust_coeff, positive=True),
        rotor_speed_max_rad_s=node.number("rotor_speed_max_rad_s", d.rotor_speed_max_rad_s, positive=True),
        rotors_reversible=node.boolean("rotors_reversible", d.rotors_reversible),
        airmode=node.boolean("airmode", d.airmode),
    )
    node.finish()
    return a


class Preset(NamedTuple):
    step_n: float
    torque_nm: float
    pulse_m_s2: float


DISTURBANCE_PRESETS: dict[str, Preset] = {
    "nominal": Preset(step_n=2.0, torque_nm=0.6, pulse_m_s2=10.0),  # Eq. (67)
    "increased": Preset(step_n=3.0, torque_nm=0.8, pulse_m_s2=12.0),  # Eq. (68)
    "none": Preset(step_n=0.0, torque_nm=0.0, pulse_m_s2=0.0),
}


def _disturbances(node: _Node, preset_override: str | None) -> DisturbanceConfig:
    preset_name = node.choice("preset", "nominal", tuple(DISTURBANCE_PRESETS))
    if preset_override is not None:
        preset_name = preset_override
    p = DISTURBANCE_PRESETS[preset_name]
    step = node.child("leader_step")
    torque = node.child("leader_torque")
    pulse = node.child("follower_pulse")
    centers = pulse.raw("centers_s", [10.0, 60.0])
    if not isinstance(centers, list) or len(centers) > MAX_EVENTS or not all(_time(x) for x in centers):
        pulse.fail(
            pulse.key("centers_s"),
            f"expected a list of at most {MAX_EVENTS} times in [0, {MAX_DURATION_S:g}] s, "
            f"got {_show(centers)}",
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
    )
    for sub in (step, torque, pulse):
        sub.finish()
    node.finish()
    return cfg


def _rates(node: _Node, outer_override: float | None) -> Rates:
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


def _limits(node: _Node) -> LimitsConfig:
    tilt = node.number("max_tilt_deg", None, optional=True)
    if not math.isnan(tilt) and not 0.0 < tilt <= 90.0:
        node.fail(
            node.key("max_tilt_deg"),
            f"expected an angle in (0, 90] degrees or null (90: never upside down), got {tilt:g}",
        )
    lo = node.number("thrust_min_weight", 0.0, minimum=0.0)
    if lo >= 1.0:
        node.fail(
            node.key("thrust_min_weight"), f"expected less than 1 (the vehicle could not descend), got {lo:g}"
        )
    hi = node.number("thrust_max_weight", 3.0, positive=True)
    if hi <= lo:
        node.fail(node.key("thrust_max_weight"), f"expected more than thrust_min_weight ({lo:g}), got {hi:g}")
    box_min = box_max = None
    if node.has("geofence_enu_m"):
        box = node.child("geofence_enu_m")
        box_min, box_max = box.vector("min"), box.vector("max")
        if not all(a < b for a, b in zip(box_min, box_max, strict=True)):
            box.fail(
                box.key("max"), f"expected every coordinate above min {list(box_min)}, got {list(box_max)}"
            )
        box.finish()
    separation = node.number("min_separation_m", 1.0, minimum=0.0)
    leader_tol = node.number("leader_tolerance_m", 0.5, positive=True)
    formation_tol = node.number("formation_tolerance_m", 0.5, positive=True)
    tol_time = node.number("tolerance_time_s", 3.0, minimum=0.0)
    share = node.number("tilt_limit_share", 0.05, minimum=0.0)
    if share > 1.0:
        node.fail(
            node.key("tilt_limit_share"), f"expected a share of the steady phase in [0, 1], got {share:g}"
        )
    max_error = node.number("max_error_m", 10.0, positive=True)
    max_speed = node.number("max_speed_m_s", 15.0, positive=True)
    max_alt = node.number("max_altitude_m", None, optional=True, positive=True)
    node.finish()
    return LimitsConfig(
        math.radians(90.0 if math.isnan(tilt) else tilt),
        lo,
        hi,
        box_min,
        box_max,
        separation,
        leader_tol,
        formation_tol,
        tol_time,
        share,
        max_error,
        max_speed,
        None if math.isnan(max_alt) else max_alt,
    )


def _response(node: _Node, name: str) -> ResponseModel | None:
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


def _attitude(root: _Node) -> AttitudeConfig:
    value = root.raw("attitude")
    if isinstance(value, str):
        if value not in ("autopilot", "companion"):
            root.fail(
                "attitude", f"expected autopilot, companion or a mapping with loop:, got {_show(value)}"
            )
        return AttitudeConfig(loop=value)
    node = root.child("attitude")
    delay = node.number("loop_delay_s", None, optional=True, minimum=0.0)
    cfg = AttitudeConfig(
        loop=node.choice("loop", "autopilot", ("autopilot", "companion")),
        model=_response(node, "model"),
        thrust_model=_response(node, "thrust_model"),
        identify=node.boolean("identify", False),
        loop_delay_s=None if math.isnan(delay) else delay,
    )
    node.finish()
    return cfg


def _vec(x: Array) -> Vec3:
    return (float(x[0]), float(x[1]), float(x[2]))


def _vehicles(root: _Node, formation: Formation, reference: Trajectory) -> tuple[VehicleConfig, ...]:
    """The fleet: one leader at the reference's start, followers at their slots (Eq. 66)
    unless the config places them."""
    ref0 = reference(np.array([0.0]))
    leader_spawn = _vec(ref0.pos[0])
    slots = [_vec(p) for p in slot_positions(formation, ref0.pos[0], float(ref0.yaw[0]))]
    raw = root.raw("vehicles")
    if raw is None:
        fleet = [VehicleConfig("leader", "leader", leader_spawn)]
        fleet += [VehicleConfig(f"follower{i + 1}", "follower", p) for i, p in enumerate(slots)]
        return tuple(fleet)
    if not isinstance(raw, list) or not 1 <= len(raw) <= MAX_FOLLOWERS + 1:
        root.fail("vehicles", f"expected a list of 1 to {MAX_FOLLOWERS + 1} vehicles, got {_show(raw)}")
    for i, v in enumerate(raw):
        if not isinstance(v, Mapping):
            root.fail(f"vehicles[{i}]", f"expected a mapping with name, role, spawn_enu_m, got {_show(v)}")
        if v.get("role", "follower") not in ("leader", "follower"):
            root.fail(f"vehicles[{i}].role", f"expected one of leader, follower, got {_show(v.get('role'))}")
    roles = [v.get("role", "follower") for v in raw]
    if roles.count("leader") != 1:
        root.fail("vehicles", "expected exactly one vehicle with role: leader")
    if roles.count("follower") != formation.count:
        root.fail(
            "vehicles",
            f"expected {formation.count} followers (one per formation slot), got {roles.count('follower')}",
        )
    vehicles: list[VehicleConfig] = []
    free_slots = iter(slots)
    for i, item in enumerate(raw):
        node = _Node(item, root.source, f"vehicles[{i}]")
        name = node.raw("name", f"vehicle{i}")
        if not isinstance(name, str) or not VEHICLE_NAME.fullmatch(name):
            node.fail(
                node.key("name"),
                f"expected 1 to 16 of the characters A-Z a-z 0-9 _ . - (the name goes into the log's "
                f"vehicle table), got {_show(name)}",
            )
        role = node.choice("role", "follower", ("leader", "follower"))
        default = leader_spawn if role == "leader" else next(free_slots)
        vehicles.append(_vehicle(node, name, role, node.vector("spawn_enu_m", default)))
        node.finish()
    first: dict[str, int] = {}
    for i, v in enumerate(vehicles):
        if v.name in first:
            root.fail(
                f"vehicles[{i}].name",
                f"expected a name no other vehicle has, got {v.name!r} (also vehicles[{first[v.name]}])",
            )
        first[v.name] = i
    return tuple(vehicles)


def _vehicle(node: _Node, name: str, role: str, spawn: Vec3) -> VehicleConfig:
    url = node.raw("url")
    if url is not None:
        text = isinstance(url, str) and url.isprintable() and len(url) <= 200
        problem = url_problem(url) if text else "expected a pymavlink URL"
        if problem:
            node.fail(node.key("url"), f"{problem}, got {_show(url)}")
    hover = node.raw("hover_throttle", "param")
    if hover != "param":
        hover = node.number("hover_throttle", positive=True)
        if not hover < 1.0:
            node.fail(node.key("hover_throttle"), f"expected a throttle in (0, 1) or param, got {hover:g}")
    origin = node.vector("origin_enu_m") if node.has("origin_enu_m") else None
    sysid = node.integer("sysid", 0, minimum=1) if node.has("sysid") else None
    if sysid is not None and sysid > 255:
        node.fail(node.key("sysid"), f"expected a MAVLink system id 1-255, got {sysid}")
    return VehicleConfig(
        name,
        role,
        spawn,
        url=url,
        autopilot=node.choice("autopilot", "auto", ("auto", "px4", "ardupilot")),
        hover_throttle=None if hover == "param" else float(hover),
        origin_enu_m=origin,
        sysid=sysid,
        attitude_model=_response(node, "attitude_model"),
        signing_key_file=key_file_path(node, "signing_key_file") if node.has("signing_key_file") else None,
    )


def _sim_bytes_per_s(rates: Rates, record_hz: float, n_vehicles: int) -> float:
    # at least 10 Hz: the pre-flight check samples the mission at 10 Hz
    ticks = max(rates.outer_hz, 10.0) * SIM_TICK_BYTES
    return n_vehicles * (ticks + min(record_hz, rates.outer_hz) * SIM_RECORD_BYTES)


def check_size(source: str, key: str, duration_s: float, bytes_per_s: float, what: str = "the run") -> None:
    """Refuse a run that would keep more than MAX_RUN_BYTES in memory (key: what to name in
    the message, ``duration_s`` or a command-line option)."""
    if duration_s * bytes_per_s > MAX_RUN_BYTES:
        raise QuadlinkError(
            f"{source}: {key}: expected at most {MAX_RUN_BYTES / bytes_per_s:.0f} s for these vehicles and "
            f"rates ({what} would keep about {duration_s * bytes_per_s / 1e9:.1f} GB in memory, at most "
            f"{MAX_RUN_BYTES / 1e9:g} GB), got {duration_s:g}"
        )


def with_duration(s: Scenario, duration_s: float, option: str = "--duration") -> Scenario:
    """The scenario with its duration replaced by a command-line value, checked as the
    file's would be."""
    from dataclasses import replace

    if not (math.isfinite(duration_s) and 0.0 < duration_s <= MAX_DURATION_S):
        raise QuadlinkError(f"{option}: expected seconds in (0, {MAX_DURATION_S:g}], got {duration_s:g}")
    check_size(s.source, option, duration_s, _sim_bytes_per_s(s.rates, s.record_hz, len(s.vehicles)))
    return replace(s, duration_s=duration_s)


def _link_key(url: str) -> tuple[str, str, str]:
    """What two vehicles' links would share: a UDP port listened on (whatever the address:
    0.0.0.0 takes them all), a remote endpoint, or a device."""
    if url.startswith(("/dev/", "COM")) or url.startswith("serial:"):
        return ("device", "", url.removeprefix("serial:").split(",")[0])
    scheme, rest = url.split(":", 1)
    host, _, port = rest.rpartition(":")
    if scheme in ("udpin", "udp", "tcpin"):
        return (f"{scheme.removesuffix('in')} port", "", port)
    host = "127.0.0.1" if host in ("localhost", "0.0.0.0") else host
    return (scheme, host, port)


def _check_links(s: Scenario) -> None:
    """One link per vehicle: ``quadlink fly`` opens each vehicle's link itself, so two on one
    port would leave the second without traffic ("no HEARTBEAT")."""
    seen: dict[tuple[str, str, str], int] = {}
    for i, v in enumerate(s.vehicles):
        if v.url is None:
            continue
        key = _link_key(v.url)
        if key in seen:
            j = seen[key]
            other = s.vehicles[j]
            shared = v.sysid is not None and other.sysid is not None and v.sysid != other.sysid
            why = (
                "several autopilots on one shared link (distinct sysid) are not supported by quadlink fly "
                "yet: give each vehicle its own link (e.g. one output of a MAVLink router each)"
                if shared
                else "expected each vehicle on its own link"
            )
            raise QuadlinkError(
                f"{s.source}: vehicles[{i}].url: {v.url!r} is the link of vehicles[{j}] "
                f"({other.url!r}): {why}"
            )
        seen[key] = i


def check_flyable(s: Scenario) -> None:
    """What ``quadlink fly`` needs beyond what ``quadlink sim`` does; raises QuadlinkError."""
    src = s.source
    if s.controller != "rise":
        raise QuadlinkError(f"{src}: controller: expected rise when flown (the PD baseline is sim-only)")
    if s.followers_model != "quadrotor":
        raise QuadlinkError(f"{src}: followers_model: expected quadrotor when flown, got {s.followers_model}")
    hz = s.flight.telemetry_hz or s.rates.outer_hz
    if s.rates.outer_hz > MAX_STREAM_HZ:
        raise QuadlinkError(
            f"{src}: rates.outer_hz: expected at most {MAX_STREAM_HZ:g} Hz when flown (setpoints follow "
            f"telemetry, which autopilots stream at {MAX_STREAM_HZ:g} Hz at most), got {s.rates.outer_hz:g}"
        )
    if hz < s.rates.outer_hz:
        raise QuadlinkError(
            f"{src}: flight.telemetry_hz: expected at least rates.outer_hz ({s.rates.outer_hz:g}), got {hz:g}"
        )
    fly_bytes_per_s = len(s.vehicles) * hz * FLY_TICK_BYTES
    check_size(src, "duration_s", s.duration_s, fly_bytes_per_s, "the flight")
    sim = s.flight.sim
    _check_links(s)
    for i, v in enumerate(s.vehicles):
        if sim is None and v.url is None:
            raise QuadlinkError(f"{src}: vehicles[{i}].url: required (a pymavlink URL) unless sim: embedded")
        if sim is not None and v.url is not None:
            raise QuadlinkError(
                f"{src}: vehicles[{i}].url: not used with sim: embedded "
                "(the simulator's ports are chosen at run time)"
            )
        if sim is not None and v.signing_key_file is not None:
            raise QuadlinkError(
                f"{src}: vehicles[{i}].signing_key_file: not used with sim: embedded "
                "(the embedded fleet signs with links.signing.key_file)"
            )
        if s.flight.world_frame == "offsets" and sim is None and v.origin_enu_m is None:
            raise QuadlinkError(
                f"{src}: vehicles[{i}].origin_enu_m: required with world.frame: offsets "
                "(where the vehicle's local origin is in the world frame)"
            )
    if sim is not None:
        ratio = s.rates.plant_hz / 250.0
        if s.rates.plant_hz < 250.0 or abs(ratio - round(ratio)) > 1e-9:
            raise QuadlinkError(
                f"{src}: rates.plant_hz: expected a multiple of 250 Hz (sitl_mock's telemetry tick), "
                f"got {s.rates.plant_hz:g}"
            )
        lock = 250.0 / s.rates.outer_hz
        if sim.lockstep and abs(lock - round(lock)) > 1e-9:
            raise QuadlinkError(
                f"{src}: rates.outer_hz: expected a rate that divides 250 Hz evenly in lockstep "
                f"(50, 125, 250), got {s.rates.outer_hz:g}"
            )


@dataclass(frozen=True)
class SigningKeys:
    """Each vehicle's MAVLink 2 signing key (None: unsigned), read from the config's key files,
    and the warnings their reading gave. Its repr shows which vehicles sign, never a key."""

    by_vehicle: Mapping[str, bytes | None] = field(repr=False)
    fleet: bytes | None = field(default=None, repr=False)  # links.signing's (the embedded fleet's)
    warnings: tuple[str, ...] = ()

    def __repr__(self) -> str:
        signed = sorted(k for k, v in self.by_vehicle.items() if v is not None)
        return f"SigningKeys(signed={signed})"


def signing_keys(s: Scenario) -> SigningKeys:
    """Read every key file the config names (links.signing.key_file, vehicles[].signing_key_file);
    a QuadlinkError naming the config file and key for a file missing, unreadable or malformed."""
    cache: dict[str, tuple[bytes, str | None]] = {}
    warnings: list[str] = []

    def read(key: str, path: str) -> bytes:
        if path not in cache:
            cache[path] = read_key_file(s.source, key, path)
            if cache[path][1] is not None:
                warnings.append(cache[path][1])  # type: ignore[arg-type]
        return cache[path][0]

    fleet_path = s.flight.signing_key_file
    fleet = read("links.signing.key_file", fleet_path) if fleet_path is not None else None
    by_vehicle: dict[str, bytes | None] = {}
    for i, v in enumerate(s.vehicles):
        own = v.signing_key_file
        by_vehicle[v.name] = read(f"vehicles[{i}].signing_key_file", own) if own is not None else fleet
    return SigningKeys(by_vehicle, fleet, tuple(warnings))


def load_scenario(
    path: str | Path,
    *,
    controller: str | None = None,
    disturbance: str | None = None,
    followers: str | None = None,
    outer_hz: float | None = None,
) -> Scenario:
    """Read and validate a scenario file; keyword arguments override what it says."""
    source = str(path)
    data = read_yaml(path, "config")
    return scenario_from_dict(
        data, source, controller=controller, disturbance=disturbance, followers=followers, outer_hz=outer_hz
    )


def load_gains(path: str | Path) -> tuple[GainSet, str]:
    """The ``gains`` key of a YAML file (a what-if's gains file, or a whole config whose gains
    are wanted): a profile name or a mapping, as in a config. Returns (gains, profile label)."""
    source = str(path)
    data = read_yaml(path, "gains file")
    root = _Node(data, source, "")
    if not isinstance(data, dict) or "gains" not in data:
        root.fail("gains", "expected a 'gains' key: a profile name (paper, real-link) or a mapping")
    return _gains(root)


def scenario_from_dict(
    data: Any,
    source: str = "<config>",
    *,
    controller: str | None = None,
    disturbance: str | None = None,
    followers: str | None = None,
    outer_hz: float | None = None,
) -> Scenario:
    root = _Node(data, source, "")
    name = root.string("name", Path(source).stem[:64] or "scenario", max_len=64)
    duration = root.number("duration_s", 100.0, positive=True, maximum=MAX_DURATION_S)
    ctl = root.choice("controller", "rise", ("rise", "pd"))
    fol = root.choice("followers_model", "point-mass", ("point-mass", "quadrotor"))
    gains, profile = _gains(root)
    rates = _rates(root.child("rates"), outer_hz)
    limits = _limits(root.child("limits"))
    airframe = _airframe(root.child("airframe"))
    reference = _reference(root.child("reference"))
    formation = _formation(root.child("formation"))
    vehicles = _vehicles(root, formation, reference)
    dist = _disturbances(root.child("disturbances"), disturbance)
    out = root.child("output")
    record_hz = out.number("record_hz", 200.0, positive=True, maximum=MAX_PLANT_HZ)
    out.finish()
    check_size(source, "duration_s", duration, _sim_bytes_per_s(rates, record_hz, len(vehicles)))
    m = root.child("metrics")
    metrics = MetricsConfig(
        settle_threshold_m=m.number("settle_threshold_m", 0.01, positive=True),
        steady_window_s=m.number("steady_window_s", 10.0, positive=True),
        diverge_error_m=m.number("diverge_error_m", 100.0, positive=True),
    )
    m.finish()
    flight = read_flight(root)
    attitude = _attitude(root)
    if attitude.identify and flight.start != "takeoff":
        root.fail("attitude.identify", "expected flight.start: takeoff (the test flies from a hover)")
    yaw_given = (
        isinstance(data, Mapping)
        and isinstance(data.get("reference"), Mapping)
        and ("yaw_deg" in data["reference"])
    )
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
