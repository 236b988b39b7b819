"""``quadlink sim`` run as a user runs it: a subprocess, real files."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _quadlink(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "quadlink", *args], cwd=cwd, capture_output=True, text=True, timeout=600
    )


def test_sim_writes_metrics_and_figures(tmp_path: Path) -> None:
    out = tmp_path / "run"
    p = _quadlink(
        "sim", "--config", "configs/paper.yaml", "--duration", "12", "--out", str(out), "--compare", "--quiet"
    )
    assert p.returncode == 0, p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert {"controller", "disturbance", "followers", "duration_s", "diverged", "vehicles"} <= set(m)
    assert m["controller"] == "rise" and m["diverged"] is False
    lead = m["vehicles"]["leader"]
    assert {
        "role",
        "rms_m",
        "steady_mean_abs_m",
        "steady_mean_norm_m",
        "max_tilt_rad",
        "events",
        "att_steady_mean_abs_rad",
        "att_events",
    } <= set(lead)
    assert json.loads((out / "metrics_pd.json").read_text())["controller"] == "pd"
    for name in ("formation_3d", "virtual_input", "leader_error", "control_inputs", "follower_errors"):
        assert (out / f"{name}.png").stat().st_size > 10_000
    assert "leader" in p.stdout and "follower6" in p.stdout
    assert f"results in {out}" in p.stdout


@pytest.mark.slow  # the paper's full scenario (PD: until it diverges at 63.6 s)
def test_divergence_exits_non_zero(tmp_path: Path) -> None:
    p = _quadlink(
        "sim", "--config", "configs/paper.yaml", "--controller", "pd", "--out", str(tmp_path), "--quiet"
    )
    assert p.returncode == 1
    assert "DIVERGED: leader diverged at t =" in p.stdout
    assert json.loads((tmp_path / "metrics.json").read_text())["diverged"] is True


def test_config_error_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text((ROOT / "configs" / "paper.yaml").read_text().replace("outer_hz: 1000", "outer_hz: fast"))
    p = _quadlink("sim", "--config", str(bad), "--out", str(tmp_path / "o"))
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0] == f"quadlink: error: {bad}: rates.outer_hz: expected a finite number, got 'fast'"
    assert "Traceback" not in p.stderr


def test_missing_config_is_one_line(tmp_path: Path) -> None:
    p = _quadlink("sim", "--config", str(tmp_path / "nope.yaml"))
    assert p.returncode == 2
    assert p.stderr.startswith("quadlink: error: ") and "cannot read" in p.stderr


def test_ctrl_c_writes_what_was_simulated(tmp_path: Path) -> None:
    import signal
    import time

    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "quadlink",
            "sim",
            "--config",
            "configs/paper.yaml",
            "--duration",
            "2000",
            "--out",
            str(tmp_path),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        head = []
        deadline = time.monotonic() + 300  # a fresh cache compiles the kernels first
        while time.monotonic() < deadline:  # into the run: the first progress line
            line = p.stderr.readline()  # type: ignore[union-attr]
            head.append(line)
            if not line or ("simulating" in line and float(line.split("%")[0].split()[-1]) >= 10.0):
                break
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
        err = "".join(head) + err
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert "INTERRUPTED at t =" in err
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["interrupted"] is True and 0 < m["duration_s"] < 2000
    assert (tmp_path / "leader_error.png").exists()


def test_figures_drawn_in_parallel_are_the_serial_ones(tmp_path: Path) -> None:
    """quadlink sim draws its figures in forked processes: the same files as one by one."""
    from dataclasses import replace

    from quadlink.config.scenario import load_scenario
    from quadlink.report.paper_figures import all_figures
    from quadlink.sim import simulate

    s = load_scenario(ROOT / "configs" / "paper.yaml")
    runs = [("RISE", simulate(replace(s, duration_s=2.0)))]
    serial = all_figures(runs, tmp_path / "serial", workers=1)
    parallel = all_figures(runs, tmp_path / "parallel", workers=3)
    assert [p.name for p in serial] == [p.name for p in parallel] and len(serial) == 5
    for a, b in zip(serial, parallel, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name
