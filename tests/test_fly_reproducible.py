"""A lockstep flight is reproducible to the bit (README, sitl_mock's "Time"): two embedded
flights of one formation give the same vehicles section of metrics.json however long their
pre-flights took in vehicle time. Until a lockstep client answers, the fleet free-runs at its
speed-up, so that length follows the wall clock; here the two differ on purpose by seconds, the
second flight's vehicles ready to arm only after the first one's mission had started."""

from __future__ import annotations

import re
from pathlib import Path

from tests.flyhelp import fly, formation_config

# A leader and two followers, with what the mission depends on inside four seconds: a gust on
# the followers at 1.5 s, the leader's step at 2.5 s, its torque all along, and estimator noise.
EDITS = {
    "formation": {"kind": "rotating_polygon", "count": 2, "radius_m": 6, "rate_rad_s": 0.1},
    "disturbances": {
        "preset": "nominal",
        "leader_step": {"enabled": True, "time_s": 2.5, "axes": "xy"},
        "leader_torque": {"enabled": True, "phase_s": 20, "axes": "xyz"},
        "follower_pulse": {"enabled": True, "centers_s": [1.5], "width_s": 0.1, "axes": "xy"},
    },
}
NOISE = {"noise_position_m": 0.002, "noise_attitude_rad": 0.001}


def _scenario_start_s(out: Path) -> float:
    """When the fleet's scenario clock started, in vehicle time (its log says)."""
    m = re.search(r"scenario clock starts at t = ([0-9.]+) s", (out / "sitl-mock.log").read_text())
    assert m is not None, f"{out}: the fleet never had every vehicle offboard"
    return float(m.group(1))


def test_two_lockstep_flights_match_bit_for_bit_whatever_their_preflight_took(tmp_path: Path) -> None:
    first = formation_config(tmp_path, "first", sim=NOISE, **EDITS)
    code_a, a = fly(first, tmp_path / "a", duration=4)
    start_a = _scenario_start_s(tmp_path / "a")
    # The same mission, its vehicles ready to arm 2 s of vehicle time after the first one's
    # began; after a long first pre-flight (a cold kernel cache: minutes at the free run's
    # speed-up) at 10 s, far short of it.
    ready_s = round(start_a) + 2 if start_a < 40.0 else 10
    second = formation_config(tmp_path, "second", sim={**NOISE, "ready_after_s": ready_s}, **EDITS)
    code_b, b = fly(second, tmp_path / "b", duration=4)
    start_b = _scenario_start_s(tmp_path / "b")
    assert abs(start_b - start_a) > 1.0, (start_a, start_b)
    assert a["completed"] and b["completed"] and a["events_s"] == b["events_s"] == [1.5, 2.5]
    differ = _differences(a["vehicles"], b["vehicles"])
    assert not differ, f"{len(differ)} figures differ, e.g. {differ[:3]}"
    assert code_a == code_b == 0


def _differences(a: object, b: object, where: str = "") -> list[tuple[str, object, object]]:
    if isinstance(a, dict) and isinstance(b, dict):
        keys = sorted(set(a) | set(b))
        return [d for k in keys for d in _differences(a.get(k), b.get(k), f"{where}.{k}")]
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [
            d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in _differences(x, y, f"{where}[{i}]")
        ]
    return [] if a == b else [(where, a, b)]
