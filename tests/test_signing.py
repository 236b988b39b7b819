"""MAVLink 2 signing: quadlink's verifier (quadlink.mavlink.signing) and sitl_mock's own
(sitl_mock.signing) on packets pymavlink encodes, against the spec's rules, and the config's
key files."""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from quadlink import cli
from quadlink.config.fleet_keys import signing_keys
from quadlink.config.scenario import load_scenario
from quadlink.errors import QuadlinkError
from quadlink.mavlink import signing
from sitl_mock import signing as vehicle_signing
from tests.flyhelp import formation_config

KEY = bytes(range(32))
OTHER = bytes(32)
NOW = signing.timestamp_of_unix(1_800_000_000.0)


def packet(key: bytes | None, ts: int, sysid: int = 1, compid: int = 1, link_id: int = 1) -> bytes:
    """A HEARTBEAT as pymavlink encodes it, signed with key at timestamp ts (or unsigned)."""
    enc = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        enc.signing.secret_key = key
        enc.signing.sign_outgoing = True
        enc.signing.link_id = link_id
        enc.signing.timestamp = ts
    return bytes(enc.heartbeat_encode(2, 12, 0, 0, 3).pack(enc))


def quadlink_verifier(now: int = NOW) -> signing.LinkSigning:
    return signing.LinkSigning(KEY, 0, clock=lambda: now)


def sitl_verifier(now: int = NOW) -> vehicle_signing.Signer:
    return vehicle_signing.Signer(KEY, clock=lambda: now)


@pytest.mark.parametrize("make", [quadlink_verifier, sitl_verifier])
def test_the_spec_rules(make) -> None:  # type: ignore[no-untyped-def]
    v = make()
    check = v.verify if isinstance(v, signing.LinkSigning) else v.judge
    ok = signing.ACCEPTED if isinstance(v, signing.LinkSigning) else vehicle_signing.OK
    assert check(packet(None, NOW)) == "unsigned"
    assert check(packet(OTHER, NOW)) == "bad signature"
    tampered = bytearray(packet(KEY, NOW))
    tampered[10] ^= 1  # a payload byte: the CRC no longer matters, the signature does
    assert check(bytes(tampered)) == "bad signature"
    assert check(packet(KEY, NOW - signing.MAX_BEHIND - 1)) == "too old"  # a new stream a minute behind
    assert check(packet(KEY, NOW - signing.MAX_BEHIND)) == ok  # exactly a minute: still taken
    genuine = packet(KEY, NOW + 5)
    assert check(genuine) == ok
    assert check(genuine) == "replayed"  # the same packet again
    assert check(packet(KEY, NOW + 5)) == "replayed"  # not newer than the last of its stream
    assert check(packet(KEY, NOW + 6)) == ok
    assert check(packet(KEY, NOW + 1, link_id=2)) == ok  # another link id is another stream
    assert check(packet(KEY, NOW + 1, sysid=2)) == ok  # ... as is another system


def test_a_forged_future_timestamp_locks_pymavlink_out_but_not_the_verifiers() -> None:
    """DESIGN.md s8: pymavlink records the stream's timestamp before it checks the signature.
    A forged packet (another key) on the vehicle's stream with a timestamp an hour ahead, then
    the genuine stream: pymavlink refuses the genuine packets, both verifiers take them."""
    forged = packet(OTHER, NOW + 360_000_000)
    genuine = [packet(KEY, NOW + k) for k in range(1, 4)]

    rx = mav.MAVLink(None)
    rx.signing.secret_key = KEY
    rx.signing.timestamp = NOW
    assert rx.check_signature(bytearray(forged), 1, 1) is False  # refused, but ...
    assert [rx.check_signature(bytearray(p), 1, 1) for p in genuine] == [False] * 3  # ... locked out

    ours = quadlink_verifier()
    assert ours.verify(forged) == signing.BAD_SIGNATURE
    assert [ours.verify(p) for p in genuine] == [signing.ACCEPTED] * 3
    theirs = sitl_verifier()
    assert theirs.judge(forged) == vehicle_signing.WRONG_KEY
    assert [theirs.judge(p) for p in genuine] == [vehicle_signing.OK] * 3


def test_our_timestamps_never_go_backwards() -> None:
    """10 us units since 2015-01-01 from the clock, but never behind the last one sent nor the
    newest accepted, whatever the clock does (NTP stepping it back)."""
    clock = [NOW]
    s = signing.LinkSigning(KEY, 7, clock=lambda: clock[0])
    assert signing.timestamp_of_unix(signing.EPOCH_UNIX_S + 1.5) == 150_000
    enc = mav.MAVLink(None, srcSystem=255, srcComponent=191)
    from quadlink.mavlink.link import _Signing

    enc.signing = _Signing(s)
    stamps = []
    for step in (0, 0, -500_000, 0, 100):
        clock[0] += step
        data = bytes(enc.heartbeat_encode(6, 8, 0, 0, 4).pack(enc))
        assert data[-13] == 7  # our link id
        stamps.append(int.from_bytes(data[-12:-6], "little"))
        assert signing.signature_ok(KEY, data)
    assert all(b > a for a, b in itertools.pairwise(stamps)), stamps
    assert stamps[0] == NOW and stamps[-1] == stamps[-2] + 1
    assert s.verify(packet(KEY, NOW + 10_000)) == signing.ACCEPTED
    assert s.timestamp >= NOW + 10_000  # the newest accepted moves ours on (the spec's rule)
    assert KEY.hex() not in repr(s) and str(list(KEY)) not in repr(s)


# ----------------------------------------------------------------------------- key files


def _config(tmp: Path, key_text: str | None = KEY.hex(), mode: int = 0o600, **edits: object) -> Path:
    if key_text is not None:
        (tmp / "keys").mkdir(exist_ok=True)
        path = tmp / "keys" / "fleet.key"
        path.write_text(key_text, encoding="ascii")
        path.chmod(mode)
    return formation_config(tmp, links={"signing": {"key_file": "keys/fleet.key"}}, **edits)


def test_a_key_file_relative_to_the_config(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = _config(tmp_path, f"\n  {KEY.hex().upper()}  \n")
    monkeypatch.chdir("/")
    keys = signing_keys(load_scenario(cfg))
    assert keys.fleet == KEY and set(keys.by_vehicle.values()) == {KEY} and not keys.warnings
    assert KEY.hex() not in repr(keys) and KEY.hex() not in cfg.read_text()


def test_a_vehicle_key_overrides_the_fleet_key(tmp_path: Path) -> None:
    (tmp_path / "own.key").write_text(OTHER.hex())
    (tmp_path / "own.key").chmod(0o600)
    vehicles = [{"name": "leader", "role": "leader", "url": "udpin:127.0.0.1:47411"}]
    vehicles += [
        {"name": f"f{i}", "role": "follower", "url": f"udpin:127.0.0.1:{47412 + i}"} for i in range(6)
    ]
    vehicles[2]["signing_key_file"] = str(tmp_path / "own.key")
    cfg = _config(tmp_path, sim="none", vehicles=vehicles)
    keys = signing_keys(load_scenario(cfg))
    assert keys.by_vehicle["f1"] == OTHER
    assert all(k == KEY for n, k in keys.by_vehicle.items() if n != "f1")


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (None, "cannot read the key file: No such file or directory"),
        ("", "got an empty file"),
        (KEY.hex()[:-2], "got 62 characters"),
        (KEY.hex()[:-1] + "g", "got 64 characters that are not all hexadecimal digits"),
        (KEY.hex() + "\n" + KEY.hex(), "got 129 characters"),
    ],
)
def test_a_bad_key_file_is_one_line_naming_file_and_key(
    tmp_path: Path, text: str | None, expected: str
) -> None:
    cfg = _config(tmp_path, text)
    with pytest.raises(QuadlinkError) as err:
        signing_keys(load_scenario(cfg))
    msg = str(err.value)
    assert msg.startswith(f"{cfg}: links.signing.key_file: {tmp_path / 'keys' / 'fleet.key'}: ")
    assert expected in msg and "64 hexadecimal digits" in msg and "\n" not in msg
    assert KEY.hex()[:20] not in msg


def test_the_key_itself_is_refused_in_the_config(tmp_path: Path) -> None:
    cfg = formation_config(tmp_path, links={"signing": {"key": KEY.hex()}})
    with pytest.raises(QuadlinkError, match=r"links\.signing\.key: not the key itself") as err:
        load_scenario(cfg)
    assert KEY.hex() not in str(err.value)


def test_check_validates_the_key_and_warns_when_others_can_read_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = _config(tmp_path, mode=0o644)
    assert cli.main(["check", "--config", str(cfg)]) == 0
    out, err = capsys.readouterr()
    assert "7 of 7 links signed" in out
    warning = [line for line in err.splitlines() if "readable by others" in line]
    assert len(warning) == 1 and "0644" in warning[0] and "chmod 600" in warning[0]
    os.chmod(tmp_path / "keys" / "fleet.key", 0o600)
    assert cli.main(["check", "--config", str(cfg)]) == 0
    assert "readable" not in capsys.readouterr().err
    (tmp_path / "keys" / "fleet.key").write_text("not a key")
    assert cli.main(["check", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "links.signing.key_file" in err and "got 9 characters" in err
