"""``--scenario FILE``: where the fleet spawns, its home, noise, faults and disturbances.

A small YAML file, every key optional::

    fleet: paper            # the paper's leader + six followers at Eq. (66), or a count
    vehicles: [{spawn_enu_m: [0, 0, 0], yaw_deg: 90}, ...]   # instead of fleet; yaw_deg is a
                            # compass heading (0 north, 90 east), heading_deg where left out
    heading_deg: 0          # every vehicle's heading unless it has its own (SITL boots facing north)
    home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488}
    physics_hz: 2000
    attitude: autopilot     # autopilot: the autopilot's own attitude and thrust path |
                            # companion: the companion loop of a vehicle carrying quadlink
    companion: rise         # rise | stock (the companion loop, with attitude: companion)
    ready_after_s: 38       # when the estimate is valid (default: the personality's, 38 ardupilot, 5 px4)
    td_r: 20
    noise: {position_m: 0.0, attitude_rad: 0.0}
    seed: 1
    faults: "loss=0.1,delay=0.02"          # the --faults syntax
    disturbances:           # the paper's Eq. (67): step and torque on vehicle 0, pulses on the rest
      step_n: 2.0, step_time_s: 50, step_axes: xyz
      torque_nm: 0.6, torque_phase_s: 20, torque_axes: xyz
      pulse_m_s2: 10, pulse_centers_s: [10, 60], pulse_width_s: 0.1, pulse_axes: xy
      wind_enu_m_s: [0, 0, 0]
      start: boot           # boot | offboard: times (and the faults' cut windows) count from
                            # when the whole fleet is offboard
    airframe: {mass_kg: 0.65, rotors_reversible: false, ...}   # quadlink's airframe keys, and
                            # calibrated_mass_kg: what the thrust curve hovers (a payload: less)
    onboard_log: logs/      # each vehicle's PX4 ULog / ArduPilot .bin here (--onboard-log);
                            # a relative folder is taken from the scenario file's folder
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from quadlink.config.yamlfile import read_yaml
from quadlink.errors import QuadlinkError
from quadlink.plant.disturbances import Loads
from quadlink.plant.dynamics import Airframe

# Eq. (66): the followers start on the hexagon of radius 6 m around the leader.
PAPER_SPAWN = np.array(
    [[0.0, 0.0, 0.0]]
    + [[6 * math.sin(k * math.pi / 3), 6 * math.cos(k * math.pi / 3), 0.0] for k in range(1, 7)]
)

_KEYS = {
    "fleet",
    "vehicles",
    "home",
    "physics_hz",
    "attitude",
    "companion",
    "ready_after_s",
    "heading_deg",
    "td_r",
    "noise",
    "seed",
    "faults",
    "disturbances",
    "airframe",
    "onboard_log",
}
_AIRFRAME = {
    "mass_kg": "mass",
    "inertia_kg_m2": "inertia",
    "drag_linear_n_s_m": "drag_linear",
    "drag_angular_n_m_s": "drag_angular",
    "arm_m": "arm",
    "torque_coeff": "torque_coeff",
    "thrust_coeff": "thrust_coeff",
    "rotor_speed_max_rad_s": "rotor_speed_max",
    "rotors_reversible": "reversible",
    "airmode": "airmode",
}


def _fail(source: str, key: str, msg: str) -> None:
    if len(msg) > 300:  # a value shown whole can be as long as the file
        msg = msg[:297] + "..."
    raise QuadlinkError(f"{source}: {key}: {msg}")


def _num(source: str, d: dict[str, Any], key: str, default: float, path: str) -> float:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        _fail(source, f"{path}{key}", f"expected a finite number, got {v!r}")
    return float(v)


def _axes(source: str, d: dict[str, Any], key: str, default: str, path: str) -> np.ndarray:
    v = d.get(key, default)
    if not isinstance(v, str) or not v or set(v) - set("xyz"):
        _fail(source, f"{path}{key}", f"expected letters from x, y, z, got {v!r}")
    return np.array([float(c in v) for c in "xyz"])


def load(path: str | Path, n: int | None) -> dict[str, Any]:
    """Read a scenario into FleetConfig keyword arguments (plus ``n``)."""
    source = str(path)
    data = read_yaml(path, "scenario") or {}
    if not isinstance(data, dict):
        _fail(source, "(top level)", "expected a mapping")
    for key in data:
        if key not in _KEYS:
            _fail(source, str(key)[:40], f"unknown key (known: {', '.join(sorted(_KEYS))})")
    _check_bounds(source, data)
    out: dict[str, Any] = {}
    spawn, yaw = _spawn(source, data, n)
    out["n"], out["spawn_enu"], out["yaw_enu"] = len(spawn), spawn, yaw
    home = data.get("home") or {}
    out["home_lat_deg"] = _num(source, home, "lat_deg", 47.397742, "home.")
    out["home_lon_deg"] = _num(source, home, "lon_deg", 8.545594, "home.")
    out["home_alt_m"] = _num(source, home, "alt_m", 488.0, "home.")
    out["physics_hz"] = _num(source, data, "physics_hz", 2000.0, "")
    if not (out["physics_hz"] >= 250.0 and (out["physics_hz"] / 250.0).is_integer()):
        _fail(
            source,
            "physics_hz",
            f"expected a multiple of 250 Hz (the telemetry tick), got {out['physics_hz']:g}",
        )
    out["td_r"] = _num(source, data, "td_r", 20.0, "")
    out["seed"] = int(_num(source, data, "seed", 1, ""))
    companion = data.get("companion", "rise")
    if companion not in ("rise", "stock"):
        _fail(source, "companion", f"expected rise or stock, got {companion!r}")
    out["companion"] = companion
    if "attitude" in data:
        attitude = data["attitude"]
        if attitude not in ("autopilot", "companion"):
            _fail(source, "attitude", f"expected autopilot or companion, got {attitude!r}")
        out["attitude"] = attitude
    if "ready_after_s" in data and data["ready_after_s"] is not None:
        out["ready_after_s"] = _num(source, data, "ready_after_s", 0.0, "")
        if out["ready_after_s"] < 0.0:
            _fail(source, "ready_after_s", f"expected seconds >= 0, got {data['ready_after_s']!r}")
    if "heading_deg" in data:
        out["heading_deg"] = _num(source, data, "heading_deg", 0.0, "")
    noise = data.get("noise") or {}
    out["noise_pos_m"] = _num(source, noise, "position_m", 0.0, "noise.")
    out["noise_att_rad"] = _num(source, noise, "attitude_rad", 0.0, "noise.")
    if "faults" in data:
        out["faults_spec"] = str(data["faults"])
    if "disturbances" in data:
        d = data["disturbances"] or {}
        out["loads"] = _loads(source, d, out["n"])
        start = d.get("start", "boot")
        if start not in ("boot", "offboard"):
            _fail(source, "disturbances.start", f"expected boot or offboard, got {start!r}")
        out["loads_start"] = start
    if "airframe" in data:
        frame = dict(data["airframe"] or {})
        if "calibrated_mass_kg" in frame:  # the thrust curve's, not the plant's
            out["calibrated_mass_kg"] = _num(source, frame, "calibrated_mass_kg", 0.0, "airframe.")
            if out["calibrated_mass_kg"] <= 0:
                _fail(source, "airframe.calibrated_mass_kg", "expected a number > 0")
            del frame["calibrated_mass_kg"]
        out["airframe"] = _airframe(source, frame)
    if "onboard_log" in data:
        folder = data["onboard_log"]
        if not isinstance(folder, str) or not folder:
            _fail(source, "onboard_log", f"expected a folder, got {folder!r}")
        out["onboard_log"] = str(Path(path).parent / folder)  # an absolute folder stays as it is
    return out


def _airframe(source: str, d: dict[str, Any]) -> Airframe:
    kw: dict[str, Any] = {}
    for key, value in d.items():
        if key not in _AIRFRAME:
            _fail(source, f"airframe.{key}", f"unknown key (known: {', '.join(sorted(_AIRFRAME))})")
        if key in ("rotors_reversible", "airmode"):
            if not isinstance(value, bool):
                _fail(source, f"airframe.{key}", f"expected true or false, got {value!r}")
            kw[_AIRFRAME[key]] = value
        elif isinstance(value, list):
            if not (len(value) == 3 and all(isinstance(c, (int, float)) and c >= 0 for c in value)):
                _fail(source, f"airframe.{key}", f"expected 3 numbers >= 0, got {value!r}")
            kw[_AIRFRAME[key]] = tuple(float(c) for c in value)
        else:
            kw[_AIRFRAME[key]] = _num(source, d, key, 0.0, "airframe.")
            if kw[_AIRFRAME[key]] <= 0:
                _fail(source, f"airframe.{key}", f"expected a number > 0, got {value!r}")
    return Airframe(**kw)


def _spawn(source: str, data: dict[str, Any], n: int | None) -> tuple[np.ndarray, np.ndarray]:
    if "vehicles" in data:
        rows = data["vehicles"]
        if not isinstance(rows, list) or not rows:
            _fail(source, "vehicles", "expected a list of {spawn_enu_m, yaw_deg}")
        spawn, yaw = [], []
        for i, v in enumerate(rows):
            p = v.get("spawn_enu_m") if isinstance(v, dict) else None
            if not (isinstance(p, list) and len(p) == 3 and all(isinstance(c, (int, float)) for c in p)):
                _fail(source, f"vehicles[{i}].spawn_enu_m", f"expected [x, y, z] in metres, got {p!r}")
            spawn.append([float(c) for c in p])  # type: ignore[union-attr]
            if "yaw_deg" in v:  # type: ignore[operator]
                yaw.append(math.radians(90.0 - _num(source, v, "yaw_deg", 0.0, f"vehicles[{i}].")))
            else:
                yaw.append(math.nan)  # the fleet's heading (heading_deg, --heading)
        return np.array(spawn), np.array(yaw)
    fleet = data.get("fleet", "paper")
    if fleet == "paper":
        return PAPER_SPAWN.copy(), np.full(7, math.nan)
    count = fleet if isinstance(fleet, int) and fleet > 0 else n
    if count is None:
        raise QuadlinkError(f"{source}: fleet: expected paper or a vehicle count, got {fleet!r}")
    return np.array([[3.0 * i, 0.0, 0.0] for i in range(count)]), np.full(count, math.nan)


def _loads(source: str, d: dict[str, Any], n: int) -> Loads:
    p = "disturbances."
    lead = np.zeros((n, 1))
    lead[0] = 1.0
    centers = d.get("pulse_centers_s", [10.0, 60.0])
    if not isinstance(centers, list):
        _fail(source, f"{p}pulse_centers_s", f"expected a list of times, got {centers!r}")
    wind = d.get("wind_enu_m_s", [0.0, 0.0, 0.0])
    if not (isinstance(wind, list) and len(wind) == 3):
        _fail(source, f"{p}wind_enu_m_s", f"expected [x, y, z] in m/s, got {wind!r}")
    return Loads(
        step_time=_num(source, d, "step_time_s", 50.0, p),
        step_amp=lead * _num(source, d, "step_n", 0.0, p) * _axes(source, d, "step_axes", "xyz", p),
        torque_phase=_num(source, d, "torque_phase_s", 20.0, p),
        torque_amp=lead * _num(source, d, "torque_nm", 0.0, p) * _axes(source, d, "torque_axes", "xyz", p),
        pulse_centers=np.array([float(c) for c in centers]),
        pulse_width=_num(source, d, "pulse_width_s", 0.1, p),
        pulse_amp=(1.0 - lead)
        * _num(source, d, "pulse_m_s2", 0.0, p)
        * _axes(source, d, "pulse_axes", "xy", p),
        wind=np.tile(np.array([float(c) for c in wind]), (n, 1)),
    )


# What a scenario may ask for. The fleet's size sets its memory and CPU; the rest are sanity
# bounds that keep the arithmetic finite (the CLI bounds --vehicles the same way).
MAX_VEHICLES = 1000
MAX_PHYSICS_HZ = 20_000.0
MAX_EVENTS = 1_000
MAX_COORD_M = 1e6
_SUBKEYS = {
    "home": {"lat_deg", "lon_deg", "alt_m"},
    "noise": {"position_m", "attitude_rad"},
    "disturbances": {
        "step_n", "step_time_s", "step_axes", "torque_nm", "torque_phase_s", "torque_axes",
        "pulse_m_s2", "pulse_centers_s", "pulse_width_s", "pulse_axes", "wind_enu_m_s", "start",
    },
}  # fmt: skip


def _short(value: Any) -> str:
    text = repr(value) if not isinstance(value, (list, dict)) else f"a {type(value).__name__}"
    return text if len(text) <= 60 else text[:57] + "..."


def _finite(value: Any, low: float, high: float) -> bool:
    return (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(value)
        and low <= value <= high
    )


def _check_mapping(source: str, data: dict[str, Any], key: str) -> dict[str, Any]:
    d = data.get(key)
    if d is None:
        return {}
    if not isinstance(d, dict):
        _fail(source, key, f"expected a mapping, got {_short(d)}")
    for sub in d:
        if key in _SUBKEYS and sub not in _SUBKEYS[key]:
            _fail(
                source, f"{key}.{str(sub)[:40]}", f"unknown key (known: {', '.join(sorted(_SUBKEYS[key]))})"
            )
    return d  # type: ignore[no-any-return]


def _check_range(source: str, d: dict[str, Any], key: str, low: float, high: float, path: str = "") -> None:
    if key in d and not _finite(d[key], low, high):
        _fail(source, f"{path}{key}", f"expected a number in [{low:g}, {high:g}], got {_short(d[key])}")


def _check_vector(
    source: str, value: Any, key: str, low: float = -MAX_COORD_M, high: float = MAX_COORD_M
) -> None:
    if not (isinstance(value, list) and len(value) == 3 and all(_finite(c, low, high) for c in value)):
        _fail(source, key, f"expected [x, y, z], 3 numbers in [{low:g}, {high:g}], got {_short(value)}")


def _check_bounds(source: str, data: dict[str, Any]) -> None:
    """Refuse what the readers below would take but the fleet cannot use: sizes that set
    memory, non-finite or absurd numbers, unknown keys in the small mappings."""
    fleet = data.get("fleet", "paper")
    if fleet != "paper" and not (_finite(fleet, 1, MAX_VEHICLES) and isinstance(fleet, int)):
        _fail(source, "fleet", f"expected paper or a vehicle count 1-{MAX_VEHICLES}, got {_short(fleet)}")
    if "vehicles" in data:
        rows = data["vehicles"]
        if not isinstance(rows, list) or not 1 <= len(rows) <= MAX_VEHICLES:
            _fail(source, "vehicles", f"expected a list of 1 to {MAX_VEHICLES} {{spawn_enu_m, yaw_deg}}")
        for i, v in enumerate(rows):
            if not isinstance(v, dict) or set(v) - {"spawn_enu_m", "yaw_deg"}:
                _fail(
                    source, f"vehicles[{i}]", f"expected a mapping {{spawn_enu_m, yaw_deg}}, got {_short(v)}"
                )
            _check_vector(source, v.get("spawn_enu_m"), f"vehicles[{i}].spawn_enu_m")
            _check_range(source, v, "yaw_deg", -3600.0, 3600.0, f"vehicles[{i}].")
    home = _check_mapping(source, data, "home")
    _check_range(source, home, "lat_deg", -90.0, 90.0, "home.")
    _check_range(source, home, "lon_deg", -180.0, 180.0, "home.")
    _check_range(source, home, "alt_m", -12_000.0, 100_000.0, "home.")
    _check_range(source, data, "physics_hz", 250.0, MAX_PHYSICS_HZ)
    _check_range(source, data, "td_r", 1e-6, 1e6)
    if "seed" in data and not (isinstance(data["seed"], int) and _finite(data["seed"], 0, 2**32 - 1)):
        _fail(source, "seed", f"expected a whole number 0 to {2**32 - 1}, got {_short(data['seed'])}")
    noise = _check_mapping(source, data, "noise")
    _check_range(source, noise, "position_m", 0.0, 100.0, "noise.")
    _check_range(source, noise, "attitude_rad", 0.0, 3.2, "noise.")
    if "faults" in data and not (isinstance(data["faults"], str) and len(data["faults"]) <= 1000):
        _fail(
            source,
            "faults",
            f"expected a fault spec such as 'loss=0.1,delay=0.02', got {_short(data['faults'])}",
        )
    d = _check_mapping(source, data, "disturbances")
    for key in ("step_n", "torque_nm", "pulse_m_s2", "step_time_s", "torque_phase_s"):
        _check_range(source, d, key, -1e6, 1e6, "disturbances.")
    _check_range(source, d, "pulse_width_s", 1e-6, 1e6, "disturbances.")
    centers = d.get("pulse_centers_s", [])
    if not (
        isinstance(centers, list) and len(centers) <= MAX_EVENTS and all(_finite(c, 0, 1e9) for c in centers)
    ):
        _fail(
            source,
            "disturbances.pulse_centers_s",
            f"expected at most {MAX_EVENTS} times >= 0 s, got {_short(centers)}",
        )
    if "wind_enu_m_s" in d:
        _check_vector(source, d["wind_enu_m_s"], "disturbances.wind_enu_m_s", -100.0, 100.0)
    airframe = _check_mapping(source, data, "airframe")
    for key, value in airframe.items():
        if isinstance(value, list):
            _check_vector(source, value, f"airframe.{key}", 0.0, 1e6)
        elif not isinstance(value, bool):
            _check_range(source, airframe, key, 0.0, 1e6, "airframe.")
