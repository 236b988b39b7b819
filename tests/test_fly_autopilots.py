"""The formation on vehicles that answer like real PX4 and ArduPilot (issue "Fly real
autopilots"): the shipped SITL configs flown as a user flies them, against a free-running
``sitl-mock`` started as their comments say (facing north; ArduPilot ready after 40 s), and
the paper's gains forced onto such vehicles, which must come out NOT OK, naming them.

Flights are shortened (the README's figures are from the full 100 s) and the fleet runs at a
speed-up; every wait is on the flight's own clock, never on a wall-clock window.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from quadlink import cli
from tests.flyhelp import fly, formation_config
from tests.sitlfleet import ROOT, fly_subprocess, pointed_at, sitl_fleet

STEADY_M = 0.020  # the figure: leader and followers
TILT_AFTER_JOIN_DEG = 20.0
START_TRANSIENT_M = 0.5


def _assert_holds(doc: dict[str, Any]) -> None:
    assert doc["completed"] and not doc["diverged"] and doc["vehicles_lost"] == []
    for name, v in doc["vehicles"].items():
        m = v["mission"]
        assert v["steady_mean_norm_m"] <= STEADY_M, (name, v["steady_mean_norm_m"])
        assert m["max_tilt_after_join_deg"] <= TILT_AFTER_JOIN_DEG, (name, m)
        assert m["start_transient_m"] <= START_TRANSIENT_M, (name, m)
        assert m["max_tilt_join_deg"] <= TILT_AFTER_JOIN_DEG, (name, m)
        assert m["tilt_limit_share"] == 0.0, (name, m)
    assert doc["verdict"] is None


@pytest.mark.parametrize(
    ("config", "personality", "args"),
    [
        ("px4-sitl.yaml", "px4", ()),
        ("ardupilot-sitl.yaml", "ardupilot", ("--ready-after", "40")),
    ],
)
def test_a_shipped_sitl_config_holds_the_formation(
    tmp_path: Path, config: str, personality: str, args: tuple[str, ...]
) -> None:
    with sitl_fleet(personality, 7, "--speedup", "2", *args) as (base, _proc):
        cfg = pointed_at(ROOT / "configs" / config, base, tmp_path)
        run = fly_subprocess(cfg, tmp_path / "run", 30)
    assert run.returncode == 0, run.stderr[-3000:]
    if personality == "ardupilot":  # it said what it waited for, and waited
        assert "waiting for the position estimates" in run.stderr
        assert "EKF has no horizontal position" in run.stderr
    assert "mission heading: 90 deg" in run.stderr  # SITL boots facing north: the heading is held
    doc = json.loads((tmp_path / "run" / "metrics.json").read_text())
    _assert_holds(doc)
    assert all(g["mu"][0] < 2.0 for name, g in doc["gains_flown"].items() if name != "leader")


def test_the_papers_gains_on_autopilots_are_not_ok_and_named(tmp_path: Path) -> None:
    """The paper's ISMC and RISE on PX4's attitude response limit-cycle (DESIGN.md s6): the
    flight says so, in its exit status and in one line naming the vehicles."""
    cfg = formation_config(
        tmp_path,
        attitude="autopilot",
        gains="paper",
        disturbances={"preset": "none"},
        limits={"formation_tolerance_m": 0.1, "leader_tolerance_m": 0.1},
    )
    code, doc = fly(cfg, tmp_path / "run", duration=12)
    assert code == 1
    out = [e["vehicle"] for e in doc["events"] if e["what"].startswith(("out of tolerance", "oscillating"))]
    assert out and doc["verdict"] is not None and all(name in doc["verdict"] for name in set(out))
    followers = {n for n in out if n.startswith("follower")}
    assert len(followers) >= 3, doc["verdict"]


def test_a_fleet_facing_north_turns_to_the_configured_yaw_without_a_swing(tmp_path: Path) -> None:
    """The embedded vehicles boot facing north while the reference says east: the mission
    starts from the leader's heading and turns at a bounded rate, the slots turning with it;
    the replay of its log rebuilds the same errors and, with the same gains, the same setpoints."""
    cfg = formation_config(
        tmp_path, sim={"heading_deg": 0.0}, disturbances={"preset": "none"}, flight={"start": "takeoff"}
    )
    code, doc = fly(cfg, tmp_path / "run", duration=14)
    assert code == 0, doc.get("verdict")
    for name, v in doc["vehicles"].items():
        assert v["mission"]["start_transient_m"] <= START_TRANSIENT_M, (name, v["mission"])
        assert v["mission"]["max_tilt_join_deg"] <= TILT_AFTER_JOIN_DEG, (name, v["mission"])
    (tmp_path / "same.yaml").write_text("gains: paper\n")
    out = tmp_path / "replay"
    argv = [
        "replay",
        str(tmp_path / "run" / "flight.tlog"),
        "--config",
        str(cfg),
        "--out",
        str(out),
        "--quiet",
    ]
    assert cli.main([*argv, "--what-if", str(tmp_path / "same.yaml")]) == 0
    replayed = json.loads((out / "metrics.json").read_text())
    for name, v in doc["vehicles"].items():
        assert replayed["vehicles"][name]["steady_mean_norm_m"] == pytest.approx(
            v["steady_mean_norm_m"], abs=1e-9
        )
    for name, w in replayed["what_if"]["vehicles"].items():
        assert max(w["max_abs_rad"]) < 2e-7, (name, w)  # yaw included: the turn is rebuilt
