"""``quadlink fly`` with MAVLink 2 signing: the embedded fleet flown signed, the one-line
errors at connect time when the two ends do not sign alike, and a vehicle whose key changes
mid-flight (sitl_mock's ``rekey`` fault): refused, counted, lost, and the flight says so."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from quadlink import cli
from sitl_mock.config import FleetConfig
from sitl_mock.harness import free_base_port, running_fleet
from tests.flyhelp import fly, formation_config

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))


def _key_file(tmp: Path, key: bytes = KEY) -> str:
    path = tmp / "fleet.key"
    path.write_text(key.hex() + "\n", encoding="ascii")
    path.chmod(0o600)
    return path.name  # relative: to the config's folder


def _sent_packets(tlog: Path) -> dict[int, tuple[int, int]]:
    """Per message id: (packets, signed packets) of what quadlink sent (system 255) in its
    flight log (its log-only records, never sent, are not signed)."""
    data = tlog.read_bytes()
    i, out = 0, {}
    while i + 8 + 12 <= len(data):
        p = data[i + 8 :]
        size = 12 + p[1] + (13 if p[2] & 1 else 0) if p[0] == 0xFD else 8 + p[1]
        if p[0] == 0xFD and p[5] == 255:
            msg_id = int.from_bytes(p[7:10], "little")
            n, signed = out.get(msg_id, (0, 0))
            out[msg_id] = (n + 1, signed + (p[2] & 1))
        i += 8 + size
    return out


def test_the_embedded_fleet_flown_signed(tmp_path: Path) -> None:
    cfg = formation_config(tmp_path, links={"signing": {"key_file": _key_file(tmp_path)}})
    out = tmp_path / "run"
    code, doc = fly(cfg, out, duration=14)
    assert code == 0, doc.get("verdict")
    assert doc["completed"] and doc["vehicles_lost"] == []
    # Nothing genuine was refused. (On a machine's first run the control kernels compile for a
    # minute or more with the links open: what the fleet sent meanwhile is then more than a
    # minute old, and refused as the spec says.)
    assert all(set(r) <= {"signing: too old"} for r in doc["refused"].values()), doc["refused"]
    sent = _sent_packets(out / "flight.tlog")
    setpoints, commands = sent[mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET], sent[mav.MAVLINK_MSG_ID_COMMAND_LONG]
    assert setpoints[0] > 1000 and setpoints[1] == setpoints[0]  # every one sent was signed
    assert commands[0] > 10 and commands[1] == commands[0]
    for f in out.rglob("*"):  # the key is in no file of the run (log, metrics, sitl-mock's log)
        if f.is_file():
            assert KEY.hex().encode() not in f.read_bytes().lower(), f


@pytest.fixture
def fleet7(request: pytest.FixtureRequest) -> Iterator[int]:
    """Seven sitl_mock vehicles, signing with request.param (None: unsigned), on free ports."""
    base = free_base_port(7)
    cfg = FleetConfig(n=7, base_port=base, speedup=1.0, signing_key=request.param, ready_after_s=0.0)
    with running_fleet(cfg):
        yield base


def _links_config(tmp: Path, base: int, key: bytes | None) -> Path:
    vehicles = [{"name": "leader", "role": "leader", "url": f"udpin:127.0.0.1:{base}"}]
    vehicles += [
        {"name": f"follower{i}", "role": "follower", "url": f"udpin:127.0.0.1:{base + i}"}
        for i in range(1, 7)
    ]
    edits: dict = {"sim": "none", "vehicles": vehicles, "timeouts": {"connect_s": 10}}
    if key is not None:
        edits["links"] = {"signing": {"key_file": _key_file(tmp, key)}}
    return formation_config(tmp, **edits)


@pytest.mark.parametrize(
    ("fleet7", "ours", "expected"),
    [
        (
            KEY,
            None,
            "its packets are signed (MAVLink 2 signing) but no key is configured: set links.signing",
        ),
        (KEY, OTHER, "its packets' signatures do not verify with the configured key"),
        (None, KEY, "its packets are not signed, but a signing key is configured"),
    ],
    indirect=["fleet7"],
    ids=["signed-vehicle-no-key", "another-key", "unsigned-vehicle"],
)
def test_signing_that_does_not_match_is_one_line_at_connect(
    tmp_path: Path, fleet7: int, ours: bytes | None, expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = _links_config(tmp_path, fleet7, ours)
    code = cli.main(["fly", "--config", str(cfg), "--out", str(tmp_path / "run"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1
    lines = [line for line in err.splitlines() if line.startswith("quadlink: error:")]
    assert len(lines) == 1 and re.match(r"quadlink: error: (leader|follower[1-6]): ", lines[0]), err
    assert expected in lines[0], err
    assert "packets refused on udpin:127.0.0.1:" in lines[0]
    assert "Traceback" not in err and "no answer" not in err and KEY.hex() not in err


def test_a_vehicle_whose_key_changes_mid_flight_is_refused_and_lost(tmp_path: Path) -> None:
    """follower2 (fleet index 2) signs and checks with another key from 4 s into the mission:
    everything it sends is refused and counted, it goes lost (no more setpoints; they would be
    refused by it anyway), its own failsafe holds it, and the flight fails with it named, the
    land command it can no longer take reported as still flying at exit."""
    cfg = formation_config(
        tmp_path, links={"signing": {"key_file": _key_file(tmp_path)}}, sim={"faults": "@2:rekey=4"}
    )
    code, doc = fly(cfg, tmp_path / "run", duration=12)
    assert code == 1
    assert doc["vehicles_lost"] == ["follower2"] and doc["completed"]
    assert doc["refused"]["follower2"]["signing: bad signature"] > 50
    assert set(doc["refused"]) == {"follower2"}
    what = [e for e in doc["events"] if e["vehicle"] == "follower2"]
    lost = [e for e in what if e["what"].startswith("lost")]
    assert len(lost) == 1 and 4.0 < lost[0]["t_s"] < 5.5, what
    assert any("refused signing: bad signature" in e["what"] for e in what)
    assert any(
        e["vehicle"] == "fleet" and "still flying at exit" in e["what"] and "follower2" in e["what"]
        for e in doc["events"]
    )
