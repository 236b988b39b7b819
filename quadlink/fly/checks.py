"""The pre-flight's verdicts, as functions of what is known (no IO): why a vehicle's link
lets nothing through (signing), what it lacks before its estimate can be flown on, its
parameters read, and the checks before arming: telemetry fresh, position valid, battery,
ground, at its start, and the formation's geometry over the whole mission (separation,
geofence). ``preflight`` does the IO steps and calls these."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from quadlink.config.scenario import Scenario
from quadlink.model.mission import travel_time
from quadlink.model.trajectory import Trajectory

from ..mavlink import mav, signing
from ..mavlink.session import Session
from .plan import MissionPlan
from .vehicle import FlightVehicle

MAX_JOIN_M = 3.0  # farther from its start place than this, a vehicle does not fly (its join path
# would cross the formation's: only the desired positions are checked for separation)


@dataclass
class Check:
    name: str
    ok: bool
    detail: str


def where(v: FlightVehicle) -> str:
    return f"{v.name} ({v.session.link.url})"


# Refused packets (and none accepted) before a vehicle's signing is judged wrong at once, rather
# than at the heartbeat timeout: a vehicle streams hundreds a second, a stray packet is one.
SIGNING_EARLY_REFUSALS = 20
SIGNING_PROBLEMS = {
    signing.NO_KEY: "its packets are signed (MAVLink 2 signing) but no key is configured: set links.signing",
    signing.UNSIGNED: (
        "its packets are not signed, but a signing key is configured (links.signing or its "
        "signing_key_file): set the same key up on the vehicle, or remove the key from the config"
    ),
    signing.BAD_SIGNATURE: (
        "its packets' signatures do not verify with the configured key (signed with another key?): "
        "check links.signing or its signing_key_file against the vehicle's key"
    ),
    signing.REPLAYED: "its signed packets are replays (timestamps not newer than ones already taken)",
    signing.TOO_OLD: (
        "its signed packets' timestamps are more than a minute behind ours (MAVLink 2 signing): "
        "the vehicle's clock is not set (GPS time)"
    ),
}


def signing_problem(v: FlightVehicle, final: bool) -> str | None:
    """Why nothing of a vehicle gets through its link's signing, or None: judged once enough
    packets were refused and none accepted, or (final) at the end of the wait."""
    link, s = v.session.link, v.session
    if s.heartbeat is not None or link.received > 0 or not link.refused:
        return None
    if not final and link.signing_refused < SIGNING_EARLY_REFUSALS:
        return None
    verdict = max(link.refused, key=lambda k: link.refused[k])
    return f"{v.name}: {SIGNING_PROBLEMS[verdict]} ({link.signing_refused} packets refused on {link.url})"


_EKF_GOOD = mav.EKF_POS_HORIZ_ABS | mav.EKF_PRED_POS_HORIZ_ABS


def not_ready(session: Session, need_home: bool = True) -> list[str]:
    """What a vehicle still lacks before its position estimate can be flown on (empty: ready).
    ArduPilot sends no LOCAL_POSITION_NED until its EKF has an origin (35-40 s after boot in
    SITL); PX4 streams it before the estimate is valid, and says ready with HOME_POSITION and
    its pre-arm bit (DESIGN.md s8)."""
    t = session.telemetry
    lacks = []
    if len(t.position_stamps) < 2:
        lacks.append("no LOCAL_POSITION_NED yet")
    if need_home and t.home is None:
        lacks.append("no HOME_POSITION")
    if t.prearm_ok is False:
        lacks.append("pre-arm checks failing")
    if t.ekf_flags is not None and (
        t.ekf_flags & _EKF_GOOD != _EKF_GOOD or t.ekf_flags & mav.EKF_CONST_POS_MODE
    ):
        lacks.append("EKF has no horizontal position")
    return lacks


def grouped(waiting: list[tuple[FlightVehicle, list[str]]]) -> str:
    """'leader, follower1: no HOME_POSITION; follower2: ...': vehicles that lack the same, once."""
    by: dict[str, list[str]] = {}
    for v, lacks in waiting:
        by.setdefault(", ".join(lacks), []).append(v.name)
    return "; ".join(f"{', '.join(names)}: {what}" for what, names in by.items())


def px4_params(v: FlightVehicle, got: dict[str, float | None]) -> Check:
    loss_t = got.get("COM_OF_LOSS_T")
    action = got.get("COM_OBL_RC_ACT")
    actions = {0: "position hold", 1: "altitude hold", 2: "manual", 3: "return", 4: "land", 5: "hold"}
    if loss_t is None or action is None:
        return Check(
            f"{v.name}: offboard-loss parameters", False, "COM_OF_LOSS_T / COM_OBL_RC_ACT unreadable"
        )
    what = actions.get(round(action), f"action {action:g}")
    return Check(
        f"{v.name}: offboard loss", True, f"after COM_OF_LOSS_T = {loss_t:g} s: {what} (COM_OBL_RC_ACT)"
    )


def checks(
    vehicles: list[FlightVehicle],
    s: Scenario,
    starts: dict[str, np.ndarray],
    reference: Trajectory | None = None,
    frame_yaw: float | None = None,
) -> list[Check]:
    """Telemetry fresh, position valid, battery, ground, the formation's geometry (flown on
    ``reference``, the mission's: the configured one turned to the leader's heading)."""
    out: list[Check] = []
    timeout = s.flight.telemetry_timeout_s
    newest = max(v.session.telemetry.position_wall for v in vehicles)
    for v in vehicles:
        t = v.session.telemetry
        age = newest - t.position_wall
        out.append(
            Check(
                f"{v.name}: telemetry fresh", age < timeout and t.attitude is not None, f"{age * 1e3:.0f} ms"
            )
        )
        pos = v.world_position()
        ok = pos is not None and bool(np.all(np.isfinite(pos)))
        detail = "unknown" if pos is None else "[" + ", ".join(f"{c:.2f}" for c in pos) + "] m (world ENU)"
        out.append(Check(f"{v.name}: position valid", ok, detail))
        if t.battery_remaining is not None and t.battery_remaining >= 0:
            pct = t.battery_remaining
            out.append(Check(f"{v.name}: battery", pct >= s.flight.battery_min_pct, f"{pct} %"))
        if s.flight.start == "ground" and t.landed_state not in (None, mav.MAV_LANDED_STATE_UNDEFINED):
            ground = t.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
            out.append(Check(f"{v.name}: on the ground", ground, "landed" if ground else "in the air"))
        if v.session.armed:
            out.append(Check(f"{v.name}: disarmed", False, "already armed: someone else is flying it"))
        if pos is not None and v.name in starts:
            gap = float(np.linalg.norm((pos - starts[v.name])[:2]))  # before any take-off
            join = travel_time(gap, s.flight.join_speed_m_s, s.flight.join_accel_m_s2)
            how = f"joins it in {join:.1f} s" if gap >= s.flight.join_min_m else "in place"
            out.append(
                Check(
                    f"{v.name}: at its start",
                    gap <= MAX_JOIN_M,
                    f"{gap:.2f} m from where the formation starts it ({how}; at most {MAX_JOIN_M:g} m)",
                )
            )
    out += formation_checks(s, reference, frame_yaw)
    return out


def desired_positions(
    s: Scenario, t: np.ndarray, reference: Trajectory | None = None, frame_yaw: float | None = None
) -> np.ndarray:
    """Where the formation puts every vehicle (T, n, 3), leader first, over times t; the slots
    turned by frame_yaw (the mission plan's), else by the reference's yaw."""
    ref = (reference or s.reference)(t)
    d, _ = s.formation.offsets(t)
    yaw = ref.yaw if frame_yaw is None else np.full(t.shape, frame_yaw)
    c, sn = np.cos(yaw), np.sin(yaw)
    world = np.empty_like(d)
    world[..., 0] = c[:, None] * d[..., 0] - sn[:, None] * d[..., 1]
    world[..., 1] = sn[:, None] * d[..., 0] + c[:, None] * d[..., 1]
    world[..., 2] = d[..., 2]
    out = np.concatenate([ref.pos[:, None, :], ref.pos[:, None, :] + world], axis=1)
    if s.flight.start == "takeoff":  # the reference starts at the take-off altitude
        out[..., 2] += s.flight.takeoff_altitude_m
    return out


def start_positions(s: Scenario, plan: MissionPlan, names: list[str]) -> dict[str, np.ndarray]:
    """Where the mission starts each vehicle (names: by the flight's vehicle index)."""
    pos = desired_positions(s, np.array([0.0]), plan.reference, plan.frame_yaw_rad)[0]
    return {name: pos[i] for i, name in enumerate(names)}


def formation_checks(
    s: Scenario, reference: Trajectory | None = None, frame_yaw: float | None = None
) -> list[Check]:
    """Desired positions over the whole mission: pairwise separation and the geofence, the
    slots in the mission's frame (without a flight: the reference's yaw)."""
    t = np.arange(0.0, s.duration_s + 1e-9, 0.1)
    pos = desired_positions(s, t, reference, frame_yaw)
    lim = s.limits
    closest = math.inf
    for i, j in itertools.combinations(range(pos.shape[1]), 2):
        closest = min(closest, float(np.min(np.linalg.norm(pos[:, i] - pos[:, j], axis=1))))
    out = [
        Check(
            "formation: separation",
            closest >= lim.min_separation_m,
            f"closest desired pair {closest:.2f} m (limit {lim.min_separation_m:g} m)",
        )
    ]
    if lim.geofence_min_enu_m is not None and lim.geofence_max_enu_m is not None:
        lo, hi = np.array(lim.geofence_min_enu_m), np.array(lim.geofence_max_enu_m)
        inside = bool(np.all((pos >= lo) & (pos <= hi)))
        span = f"{_vec(pos.min(axis=(0, 1)))} .. {_vec(pos.max(axis=(0, 1)))}"
        out.append(Check("formation: inside the geofence", inside, f"desired positions span {span} m"))
    return out


def _vec(x: np.ndarray) -> str:
    return "[" + ", ".join(f"{c:.1f}" for c in x) + "]"
