"""Hostile and mistaken files, through the commands that read them: each is one line on
stderr naming the file and the key (or line), exit 2, no traceback, promptly.

The wall-clock limit on each command is only a hang detector (a YAML alias bomb used to run
for more than 40 s at 585 MB); the figures that matter are the exit code and the message."""

from __future__ import annotations

import random
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

from quadlink.config.scenario import load_gains, load_scenario
from quadlink.config.yamlfile import MAX_BYTES, read_yaml
from quadlink.errors import QuadlinkError
from sitl_mock.scenario import _KEYS as _FLEET_KEYS
from sitl_mock.scenario import load as load_fleet_scenario

ROOT = Path(__file__).resolve().parents[1]
# quadlink's configs (configs/sitl-mock-*.yaml are sitl_mock scenarios, fuzzed as those below)
CONFIGS = sorted(
    p for p in (ROOT / "configs").glob("*.yaml") if not p.name.startswith(("sitl-mock", "sweep-"))
)
STUDIES = sorted((ROOT / "configs").glob("sweep-*.yaml"))  # quadlink sweep's study files
FORMATION = (ROOT / "configs" / "formation.yaml").read_text(encoding="utf-8")
PX4 = (ROOT / "configs" / "px4-sitl.yaml").read_text(encoding="utf-8")
HANG_S = 30.0  # a hang detector only: every one of these answers in about a second


def _laughs(key: str) -> str:
    """The classic billion laughs: 9 levels of 9 aliases, 10^9 strings once expanded."""
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]
    return "\n".join(lines) + f"\n{key}: *a9\n"


def _line_of(doc: str, text: str) -> int:
    """The 1-based line of doc where text first appears."""
    return next(n for n, line in enumerate(doc.splitlines(), 1) if text in line)


def _lines(doc: str) -> int:
    return len(doc.splitlines())


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new)


def _run(args: list[str]) -> subprocess.CompletedProcess[str]:
    t0 = time.monotonic()
    r = subprocess.run(
        args, cwd=ROOT, capture_output=True, text=True, timeout=HANG_S, stdin=subprocess.DEVNULL
    )
    assert time.monotonic() - t0 < HANG_S
    return r


def _refused(r: subprocess.CompletedProcess[str], path: Path, *words: str) -> str:
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    assert len(lines) == 1, r.stderr[-2000:]
    line = lines[0]
    assert len(line) <= 400
    assert str(path) in line
    for w in words:
        assert w in line, line
    return line


def _quadlink(*args: str) -> list[str]:
    return [sys.executable, "-m", "quadlink", *args]


def _sitl(*args: str) -> list[str]:
    return [sys.executable, "-m", "sitl_mock", *args]


BAD_CONFIGS: list[tuple[str, Callable[[], str | bytes], tuple[str, ...]]] = [
    ("laughs", lambda: _laughs("name"), ("a5", "alias")),
    ("deep-flow", lambda: "name: " + "[" * 5000 + "]" * 5000 + "\n", ("line 1", "nested too deeply")),
    ("deep-block", lambda: "".join(" " * i + f"k{i}:\n" for i in range(40)), ("k0.k1.k2", "16 levels")),
    ("binary", lambda: bytes(range(256)) * 4, ("not a text file",)),
    ("latin-1", lambda: "name: caf\xe9\n".encode("latin-1"), ("not UTF-8", "offset 9")),
    ("huge", lambda: "name: x\n" + "#" * (MAX_BYTES + 10), ("larger than 128 KiB",)),
    (
        "duration-1e308",
        lambda: _edit(FORMATION, "duration_s: 100", "duration_s: 1e308"),
        ("duration_s", "86400"),
    ),
    ("duration-1e6", lambda: _edit(FORMATION, "duration_s: 100", "duration_s: 1e6"), ("duration_s", "86400")),
    (
        "duration-nan",
        lambda: _edit(FORMATION, "duration_s: 100", "duration_s: .nan"),
        ("duration_s", "finite"),
    ),
    (
        "duration-text",
        lambda: _edit(FORMATION, "duration_s: 100", "duration_s: '100'"),
        ("duration_s", "number"),
    ),
    ("outer-2khz", lambda: _edit(FORMATION, "outer_hz: 50 ", "outer_hz: 2000 "), ("rates.outer_hz", "1000")),
    ("plant-1e9", lambda: _edit(FORMATION, "plant_hz: 2000", "plant_hz: 1e9"), ("rates.", "20000")),
    ("record-1e9", lambda: FORMATION + "output: {record_hz: 1e9}\n", ("output.record_hz", "20000")),
    ("count", lambda: _edit(FORMATION, "count: 6", "count: 100000"), ("formation.count", "254")),
    (
        "tilt-inf",
        lambda: _edit(FORMATION, "max_tilt_deg: 45", "max_tilt_deg: .inf"),
        ("limits.max_tilt_deg",),
    ),
    (
        "pulse-nan",
        lambda: _edit(FORMATION, "[10, 60]", "[.inf, .nan]"),
        ("disturbances.follower_pulse.centers_s",),
    ),
    ("mass-zero", lambda: _edit(FORMATION, "mass_kg: 0.65", "mass_kg: 0"), ("airframe.mass_kg", "> 0")),
    (
        "duplicate-key",
        lambda: _edit(FORMATION, "duration_s: 100", "duration_s: 20") + "\nduration_s: 2000\n",
        (
            "duration_s",
            "given twice",
            f"lines {_line_of(FORMATION, 'duration_s:')} and {_lines(FORMATION) + 2}",
        ),
    ),
    ("bool-key", lambda: FORMATION.replace("flight:\n", "flight:\n  on: 1\n"), ("flight", "not text")),
    (
        "same-port",
        lambda: _edit(PX4, "udpin:0.0.0.0:14541", "udpin:0.0.0.0:14540"),
        ("vehicles[1].url", "vehicles[0]", "own link"),
    ),
    (
        "shared-link-sysids",
        lambda: _edit(PX4, 'url: "udpin:0.0.0.0:14541"', 'url: "udpin:0.0.0.0:14540", sysid: 2').replace(
            'role: leader,   url: "udpin:0.0.0.0:14540"', 'role: leader, url: "udpin:0.0.0.0:14540", sysid: 1'
        ),
        ("vehicles[1].url", "shared link", "not supported"),
    ),
    (
        "name-space",
        lambda: _edit(PX4, "name: follower1,", "name: 'follower one',"),
        ("vehicles[1].name", "A-Z"),
    ),
    ("name-control", lambda: _edit(PX4, "name: follower1,", 'name: "f\\x01\\n",'), ("vehicles[1].name",)),
    (
        "name-long",
        lambda: _edit(PX4, "name: follower1,", "name: follower_number_one,"),
        ("vehicles[1].name",),
    ),
    (
        "name-twice",
        lambda: _edit(PX4, "name: follower2,", "name: follower1,"),
        ("vehicles[2].name", "also vehicles[1]"),
    ),
    (
        "thousand-vehicles",
        lambda: (
            PX4.split("vehicles:")[0]
            + "vehicles:\n"
            + "".join(
                f"  - {{name: f{i}, role: follower, url: 'udpin:0.0.0.0:{15000 + i}'}}\n" for i in range(1000)
            )
            + "flight:"
            + PX4.split("flight:")[1]
        ),
        ("vehicles", "1 to 255"),
    ),
    ("timeout-huge", lambda: _edit(PX4, "connect_s: 30", "connect_s: 1e9"), ("timeouts.connect_s", "3600")),
]


@pytest.mark.parametrize(("label", "make", "words"), BAD_CONFIGS, ids=[c[0] for c in BAD_CONFIGS])
def test_check_refuses_bad_configs(
    tmp_path: Path, label: str, make: Callable[[], str | bytes], words
) -> None:
    path = tmp_path / f"{label}.yaml"
    content = make()
    path.write_bytes(content if isinstance(content, bytes) else content.encode("utf-8"))
    _refused(_run(_quadlink("check", "--config", str(path))), path, *words)


def test_fly_and_sim_refuse_before_starting_anything(tmp_path: Path) -> None:
    laughs = tmp_path / "laughs.yaml"
    laughs.write_text(_laughs("name"))
    _refused(_run(_quadlink("fly", "--config", str(laughs), "--out", str(tmp_path / "o"))), laughs, "alias")
    same = tmp_path / "same.yaml"
    same.write_text(_edit(PX4, "udpin:0.0.0.0:14541", "udpin:0.0.0.0:14540"))
    _refused(_run(_quadlink("fly", "--config", str(same), "--out", str(tmp_path / "o"))), same, "own link")
    big = tmp_path / "big.yaml"
    big.write_text(_edit(FORMATION, "duration_s: 100", "duration_s: 1e308"))
    _refused(_run(_quadlink("sim", "--config", str(big), "--out", str(tmp_path / "s"))), big, "duration_s")
    # the command-line duration is bounded as the file's is: the run would not fit in memory
    paper = ROOT / "configs" / "paper.yaml"
    r = _run(_quadlink("sim", "--config", str(paper), "--duration", "80000", "--out", str(tmp_path / "s")))
    assert "--duration" in _refused(r, paper, "GB")


def test_sitl_mock_refuses_bad_scenarios(tmp_path: Path) -> None:
    cases = {
        "laughs": (_laughs("fleet"), ("a5", "alias")),
        "deep": ("fleet: " + "[" * 5000 + "]" * 5000 + "\n", ("nested too deeply",)),
        "dup": ("physics_hz: 2000\nseed: 1\nphysics_hz: 250\n", ("physics_hz", "lines 1 and 3")),
        "fleet": ("fleet: 100000\n", ("fleet", "1000")),
        "spawn-nan": ("vehicles: [{spawn_enu_m: [.nan, 0, 0]}]\n", ("vehicles[0].spawn_enu_m",)),
        "physics": ("physics_hz: 1e9\n", ("physics_hz", "20000")),
        "home": ("home: {lat_deg: 123}\n", ("home.lat_deg", "[-90, 90]")),
        "noise-key": ("noise: {positon_m: 0.1}\n", ("noise.positon_m", "unknown key")),
        "pulses": ("disturbances: {pulse_centers_s: [.inf]}\n", ("disturbances.pulse_centers_s",)),
        "inertia": ("airframe: {inertia_kg_m2: [.inf, 1, 1]}\n", ("airframe.inertia_kg_m2",)),
    }
    for label, (text, words) in cases.items():
        path = tmp_path / f"{label}.yaml"
        path.write_text(text)
        r = _run(_sitl("--scenario", str(path), "--duration", "0.01", "--base-port", "auto"))
        _refused(r, path, *words)
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(bytes(range(256)))
    _refused(_run(_sitl("--scenario", str(binary))), binary, "not a text file")


def test_what_if_gains_file_is_read_with_the_same_bounds(tmp_path: Path) -> None:
    gains = tmp_path / "gains.yaml"
    gains.write_text(_laughs("gains"))
    log = tmp_path / "flight.tlog"
    log.write_bytes(b"")
    r = _run(
        _quadlink(
            "replay", str(log), "--config", "configs/formation.yaml", "--what-if", str(gains),
            "--out", str(tmp_path / "o"),
        )
    )  # fmt: skip
    _refused(r, gains, "alias")
    gains.write_text("gains:\n  profile: paper\n  profile: real-link\n")
    with pytest.raises(QuadlinkError, match=r"gains.profile: given twice \(lines 2 and 3\)"):
        load_gains(gains)


def test_the_loader_reads_what_yaml_means(tmp_path: Path) -> None:
    path = tmp_path / "x.yaml"
    path.write_text("a: 1e6\nb: 3e-7\nc: '1e6'\nbase: &b {x: 1, y: 2}\nd:\n  <<: *b\n  x: 3\n")
    assert read_yaml(path) == {
        "a": 1e6,
        "b": 3e-7,
        "c": "1e6",
        "base": {"x": 1, "y": 2},
        "d": {"x": 3, "y": 2},
    }
    path.write_text("a: &x [1, *x]\n")
    with pytest.raises(QuadlinkError, match="recursive"):
        read_yaml(path)
    path.write_text("")
    assert read_yaml(path) is None


# ----------------------------------------------------------------------------- fuzz

_MUTATIONS = [
    "",
    "0",
    "-1",
    "1e308",
    "-1e308",
    ".nan",
    ".inf",
    "-.inf",
    "null",
    "true",
    "'text'",
    "[]",
    "{}",
    "[1, 2]",
    "[.nan, 0, 0]",
    "[1e300, 1e300, 1e300]",
    "99999999999999999999",
    "*nothing",
    "&a x",
    "{a: 1, a: 2}",
    "[[[[[[[[[[[[[[[[[[[[0]]]]]]]]]]]]]]]]]]]]",
    '"\\x00"',
    "!!binary aGk=",
    "!!python/object:os.system x",
    "0x10",
    "1_000",
    "~",
]


def _mutate(text: str, rng: random.Random) -> str:
    """One random edit of a config: a value replaced, a line dropped, duplicated or
    truncated, or a few characters scrambled."""
    lines = text.splitlines()
    i = rng.randrange(len(lines))
    kind = rng.randrange(5)
    if kind == 0 and ":" in lines[i]:
        head = lines[i].split(":", 1)[0]
        lines[i] = f"{head}: {rng.choice(_MUTATIONS)}"
    elif kind == 1:
        del lines[i]
    elif kind == 2:
        lines.insert(i, lines[i])
    elif kind == 3:
        lines[i] = lines[i][: rng.randrange(len(lines[i]) + 1)]
    else:
        chars = list(lines[i]) or [" "]
        for _ in range(rng.randint(1, 3)):
            chars[rng.randrange(len(chars))] = rng.choice(":[]{},&*!'\"#- 0.9e\t")
        lines[i] = "".join(chars)
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("config", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_mutated_configs_load_or_refuse_in_one_line(tmp_path: Path, config: Path) -> None:
    rng = random.Random(f"boundary-{config.stem}")
    text = config.read_text(encoding="utf-8")
    path = tmp_path / config.name
    outcomes = {"loaded": 0, "refused": 0}
    t0 = time.monotonic()
    for _ in range(100):
        mutated = text
        for _ in range(rng.randint(1, 3)):
            mutated = _mutate(mutated, rng)
        path.write_text(mutated, encoding="utf-8")
        t = time.monotonic()
        try:
            load_scenario(path)
            outcomes["loaded"] += 1
        except QuadlinkError as exc:
            msg = str(exc)
            assert msg.startswith(f"{path}: ") and "\n" not in msg and len(msg) < 500, msg
            outcomes["refused"] += 1
        assert time.monotonic() - t < 5.0, mutated  # a hang detector, not a speed figure
    assert outcomes["loaded"] > 0 and outcomes["refused"] > 0, outcomes
    assert time.monotonic() - t0 < 120.0


def test_mutated_fleet_scenarios_load_or_refuse(tmp_path: Path) -> None:
    from quadlink.config.scenario import load_scenario as load
    from quadlink.fly.embedded import sim_scenario

    doc = sim_scenario(load(ROOT / "configs" / "formation.yaml"))
    doc = {k: v for k, v in doc.items() if k in _FLEET_KEYS}  # as quadlink.fly.embedded writes it
    text = yaml.safe_dump(doc, sort_keys=False)
    rng = random.Random("boundary-sitl")
    path = tmp_path / "scenario.yaml"
    for _ in range(100):
        path.write_text(_mutate(_mutate(text, rng), rng), encoding="utf-8")
        try:
            load_fleet_scenario(path, None)
        except QuadlinkError as exc:
            assert str(exc).startswith(f"{path}: ") and "\n" not in str(exc) and len(str(exc)) < 500


@pytest.mark.parametrize("study", STUDIES, ids=[p.stem for p in STUDIES])
def test_mutated_study_files_load_or_refuse_in_one_line(tmp_path: Path, study: Path) -> None:
    """A study file (quadlink sweep) is input too: mutated, it is read or refused in one line
    naming it, and the scenario it names is read as a config is."""
    from quadlink.sweep.spec import read_sweep_file

    shutil.copy(ROOT / "configs" / "paper.yaml", tmp_path / "paper.yaml")
    rng = random.Random(f"boundary-{study.stem}")
    text = study.read_text(encoding="utf-8")
    path = tmp_path / study.name
    outcomes = {"loaded": 0, "refused": 0}
    for _ in range(100):
        mutated = text
        for _ in range(rng.randint(1, 3)):
            mutated = _mutate(mutated, rng)
        path.write_text(mutated, encoding="utf-8")
        try:
            fields = read_sweep_file(str(path))
            load_scenario(fields["config"] if fields else path)
            outcomes["loaded"] += 1
        except QuadlinkError as exc:
            msg = str(exc)
            assert msg.startswith(str(tmp_path)) and "\n" not in msg and len(msg) < 500, msg
            outcomes["refused"] += 1
    assert outcomes["loaded"] > 0 and outcomes["refused"] > 0, outcomes
