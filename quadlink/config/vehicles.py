"""The vehicles: ``airframe:`` (the simulated quadrotor every vehicle is, the plant's
defaults) and one entry of ``vehicles[]`` (its link, autopilot and calibration). Where the
fleet is placed is ``quadlink.config.placement``.

Keys::

    airframe:   {mass_kg, inertia_kg_m2, drag_linear_n_s_m, drag_angular_n_m_s, arm_m,
                 torque_coeff, thrust_coeff, rotor_speed_max_rad_s, rotors_reversible, airmode}
    vehicles[]: {name, role: leader | follower, spawn_enu_m, url, autopilot: auto | px4 | ardupilot,
                 hover_throttle: param | (0, 1), origin_enu_m, sysid, attitude_model, signing_key_file}
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from quadlink.config.attitude import read_response
from quadlink.config.flight import url_problem
from quadlink.config.node import Node, Vec3, show
from quadlink.config.signing import key_file_path
from quadlink.control.gain_rule import ResponseModel
from quadlink.plant.dynamics import Airframe

# A vehicle's name goes into the log's vehicle table, one 50-byte STATUSTEXT
# ("ql vehicle 254 NAME follower sysid 255"): 16 characters is what always fits, and
# replay splits that record on spaces.
VEHICLE_NAME = re.compile(r"[A-Za-z0-9_.-]{1,16}")
ROLES = ("leader", "follower")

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


def read_airframe(root: Node) -> AirframeConfig:
    node = root.child("airframe")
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


def read_name(node: Node, default: str) -> str:
    """A vehicle's name: what fits the log's vehicle table."""
    name = node.raw("name", default)
    if not isinstance(name, str) or not VEHICLE_NAME.fullmatch(name):
        node.fail(
            node.key("name"),
            f"expected 1 to 16 of the characters A-Z a-z 0-9 _ . - (the name goes into the log's "
            f"vehicle table), got {show(name)}",
        )
    return name


def read_vehicle(node: Node, name: str, role: str, spawn: Vec3) -> VehicleConfig:
    """The rest of one ``vehicles[]`` entry, its name, role and place read."""
    url = _url(node)
    hover = _hover_throttle(node)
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
        hover_throttle=hover,
        origin_enu_m=origin,
        sysid=sysid,
        attitude_model=read_response(node, "attitude_model"),
        signing_key_file=key_file_path(node, "signing_key_file") if node.has("signing_key_file") else None,
    )


def _url(node: Node) -> str | None:
    url = node.raw("url")
    if url is not None:
        text = isinstance(url, str) and url.isprintable() and len(url) <= 200
        problem = url_problem(url) if text else "expected a pymavlink URL"
        if problem:
            node.fail(node.key("url"), f"{problem}, got {show(url)}")
    return url


def _hover_throttle(node: Node) -> float | None:
    """A throttle in (0, 1), or None for ``param`` (read from the autopilot)."""
    if node.raw("hover_throttle", "param") == "param":
        return None
    hover = node.number("hover_throttle", positive=True)
    if not hover < 1.0:
        node.fail(node.key("hover_throttle"), f"expected a throttle in (0, 1) or param, got {hover:g}")
    return hover
