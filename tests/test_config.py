"""Scenario files: what loads, and that every mistake is one line naming file, key and
expectation."""

from pathlib import Path

import pytest
import yaml

from quadlink.config.scenario import load_scenario, scenario_from_dict
from quadlink.errors import QuadlinkError

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"


def _paper() -> dict:
    return yaml.safe_load(PAPER.read_text())


def _error(data: dict, source: str = "x.yaml") -> str:
    with pytest.raises(QuadlinkError) as exc:
        scenario_from_dict(data, source)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith(f"{source}: ")
    return msg


def test_paper_config_is_the_paper() -> None:
    s = load_scenario(PAPER)
    assert s.duration_s == 100.0
    assert [v.role for v in s.vehicles] == ["leader"] + ["follower"] * 6
    assert s.vehicles[3].spawn_enu_m == pytest.approx((0.0, -6.0, 0.0), abs=1e-12)
    assert s.rates.outer_hz == s.rates.attitude_hz == s.rates.plant_hz == 1000.0
    assert s.disturbances.event_times() == [10.0, 50.0, 60.0]
    assert s.gains.position.ks == pytest.approx([4, 4, 12])


def test_overrides_from_the_command_line() -> None:
    s = load_scenario(PAPER, controller="pd", disturbance="increased", followers="quadrotor", outer_hz=50)
    assert (s.controller, s.followers_model, s.rates.outer_hz) == ("pd", "quadrotor", 50.0)
    assert s.disturbances.step_amplitude_n == 3.0


@pytest.mark.parametrize(
    ("edit", "key", "expected"),
    [
        (lambda d: d.update(colour="red"), "colour", "unknown key"),
        (lambda d: d["rates"].update(outer_hz=-5), "rates.outer_hz", "> 0"),
        (lambda d: d["rates"].update(outer_hz=300), "rates.outer_hz", "divides plant_hz"),
        (lambda d: d.update(controller="lqr"), "controller", "one of rise, pd"),
        (lambda d: d["limits"].update(max_tilt_deg=120), "limits.max_tilt_deg", "(0, 90]"),
        (lambda d: d["airframe"].update(mass_kg="heavy"), "airframe.mass_kg", "finite number"),
        (lambda d: d["airframe"].update(inertia_kg_m2=[1, 2]), "airframe.inertia_kg_m2", "list of 3"),
        (
            lambda d: d["disturbances"]["leader_step"].update(axes="xq"),
            "disturbances.leader_step.axes",
            "x, y, z",
        ),
        (lambda d: d.update(gains={"position": {"ks": [4, -1, 12]}}), "gains.position.ks", "> 0"),
        (lambda d: d.update(gains={"position": {"lambda": [0.2, 2, 2]}}), "gains.position.lambda", "> 0.5"),
        (lambda d: d.update(gains="fast"), "gains", "profile name"),
        (lambda d: d["formation"].update(count=0), "formation.count", ">= 1"),
    ],
)
def test_mistakes_name_the_key(edit, key: str, expected: str) -> None:
    data = _paper()
    edit(data)
    msg = _error(data)
    assert f" {key}: " in msg
    assert expected in msg


def test_vehicle_list_must_match_the_formation() -> None:
    data = _paper()
    data["vehicles"] = [{"name": "lead", "role": "leader"}, {"name": "f1", "role": "follower"}]
    assert "expected 6 followers" in _error(data)


def test_unreadable_and_invalid_files(tmp_path: Path) -> None:
    with pytest.raises(QuadlinkError, match="cannot read"):
        load_scenario(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("rates: [1, 2\n")
    with pytest.raises(QuadlinkError, match=r"bad.yaml: line \d+: not valid YAML"):
        load_scenario(bad)
    top = tmp_path / "top.yaml"
    top.write_text("- 1\n- 2\n")
    with pytest.raises(QuadlinkError, match="expected a mapping"):
        load_scenario(top)


def test_explicit_gains_edit_one_loop() -> None:
    data = _paper()
    data["gains"] = {"profile": "paper", "formation": {"mu": [10, 10, 10]}, "td_r": 20}
    s = scenario_from_dict(data)
    assert s.gains.formation.mu == pytest.approx([10, 10, 10])
    assert s.gains.formation.k == pytest.approx([10, 7, 10])
    assert s.gains.td_r == 20.0
