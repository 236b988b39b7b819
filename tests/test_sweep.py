"""quadlink sweep: the definition and its samples, the batched engine's per-copy outcomes, an
unknown payload's meaning, and the command end to end with its resume after a kill."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from quadlink.config.scenario import load_scenario
from quadlink.errors import QuadlinkError
from quadlink.sim.batch import simulate_batch
from quadlink.sim.runner import Variation, _control, _Fleet, simulate
from quadlink.sweep.keys import variation_of
from quadlink.sweep.spec import SweepSpec, check_spec, parse_range

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"


def test_latin_hypercube_puts_one_sample_in_each_stratum_and_is_seeded() -> None:
    spec = SweepSpec(
        str(PAPER), (parse_range("payload=0.7:1.3"), parse_range("wind_speed_m_s=0:5")), samples=20, seed=3
    )
    pts = spec.points()
    for key, lo, hi in (("payload", 0.7, 1.3), ("wind_speed_m_s", 0.0, 5.0)):
        strata = sorted(int((p[key] - lo) / (hi - lo) * 20) for p in pts)
        assert strata == list(range(20))
    assert pts == spec.points()
    assert pts != replace(spec, seed=4).points()


def test_grid_is_every_combination() -> None:
    spec = SweepSpec(
        str(PAPER), (parse_range("payload=0.8:1.2:3"), parse_range("gains.position.ks=10:30:2")), grid=True
    )
    pts = spec.points()
    assert len(pts) == 6
    assert {p["payload"] for p in pts} == {0.8, 1.0, 1.2}
    assert {p["gains.position.ks"] for p in pts} == {10.0, 30.0}


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("payload", "expected KEY=LO:HI"),
        ("payload=1.3:0.7", "LO <= HI"),
        ("payload=0:2", r"within \[0.1, 10\]"),
        ("colour=1:2", "unknown key 'colour'"),
        ("payload=0.7:1.3:x", "whole N"),
    ],
)
def test_a_bad_range_is_one_clear_error(text: str, says: str) -> None:
    with pytest.raises(QuadlinkError, match=says):
        parse_range(text)


def test_nothing_varied_is_refused() -> None:
    with pytest.raises(QuadlinkError, match="nothing to vary"):
        check_spec(SweepSpec(str(PAPER), ()))


def test_wind_direction_is_where_it_comes_from() -> None:
    west = variation_of({"wind_speed_m_s": 2.0, "wind_from_deg": 270.0}).wind_enu_m_s
    north = variation_of({"wind_speed_m_s": 2.0, "wind_from_deg": 0.0}).wind_enu_m_s
    assert np.allclose(west, (2.0, 0.0, 0.0)) and np.allclose(north, (0.0, -2.0, 0.0))
    assert variation_of({"wind_speed_m_s": 2.0}).wind_enu_m_s == pytest.approx((2.0, 0.0, 0.0))


def test_a_payload_is_unknown_to_the_controllers_unless_recalibrated() -> None:
    """Issue 14: mass_scale used to change the weight the controllers were told."""
    s = load_scenario(PAPER, followers="quadrotor")
    heavy = Variation(mass_scale=1.3)
    nominal = s.airframe.mass_kg * 9.81
    f = _Fleet(s, [heavy])
    assert np.allclose(f.plant.mass, 1.3 * s.airframe.mass_kg)  # the plant is heavier
    assert np.allclose(_control(s, f).hover_thrust, nominal, rtol=1e-3)  # the controllers do not know
    re = replace(s, disturbances=replace(s.disturbances, recalibrated=True))
    assert np.allclose(_control(re, _Fleet(re, [heavy])).hover_thrust, 1.3 * nominal, rtol=1e-3)


def test_batched_copies_fly_exactly_as_alone_and_a_diverged_one_stops_alone() -> None:
    s = replace(load_scenario(PAPER, followers="quadrotor"), duration_s=7.0)
    vs = [
        Variation(mass_scale=1.2),
        Variation(mass_scale=0.7, inertia_scale=0.7),
        Variation(wind_enu_m_s=(3.0, 0.0, 0.0), pulse_m_s2=14.0),
    ]
    batch = simulate_batch(s, vs, record_hz=100.0)
    assert [r.diverged for r in batch] == [False, True, False]  # 30 % lighter at 1 kHz: DESIGN.md s6
    for v, r in zip(vs, batch, strict=True):
        alone = simulate(s, variations=[v], record_hz=100.0)
        assert r.names == [n.rsplit("#", 1)[0] for n in alone.names]
        assert r.diverged_reason == alone.diverged_reason
        assert np.array_equal(r.x, alone.x) and np.array_equal(r.err, alone.err)


def _sweep(out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "quadlink", "sweep", "--config", str(PAPER), "--vary", "payload=0.8:1.2"]
    argv += [
        "--vary",
        "wind_speed_m_s=0:4",
        "--samples",
        "6",
        "--duration",
        "12",
        "--tolerance",
        "steady=0.05",
        "--out",
        str(out),
        "--quiet",
        *extra,
    ]
    return subprocess.run(argv, capture_output=True, text=True, timeout=600)


def _rows(out: Path) -> dict[int, dict[str, str]]:
    with (out / "rows.csv").open(encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    numbers = [int(r["sample"]) for r in rows]
    assert len(numbers) == len(set(numbers)), "a sample was flown twice"
    return {int(r["sample"]): r for r in rows}


def test_sweep_end_to_end_then_a_resume_flies_only_what_is_missing(tmp_path: Path) -> None:
    out = tmp_path / "study"
    done = _sweep(out, "--workers", "2")
    assert done.returncode == 0, done.stderr
    first = _rows(out)
    assert sorted(first) == list(range(6))
    assert all(r["outcome"] == "ok" for r in first.values()), first
    summary = json.loads((out / "summary.json").read_text())
    assert summary["within_tolerance_share"] == 1.0 and summary["outcomes"]["ok"] == 6
    for name in ("by_payload.png", "by_wind_speed_m_s.png", "map_payload__wind_speed_m_s.png", "index.html"):
        assert (out / name).stat().st_size > 0
    # as a kill leaves it: two rows gone and a third cut in the middle
    lines = (out / "rows.csv").read_text().splitlines(keepends=True)
    (out / "rows.csv").write_text("".join(lines[:4]) + lines[4][:20])
    again = _sweep(out, "--workers", "1", "--resume")
    assert again.returncode == 0, again.stderr
    assert "3 already done; 3 to fly" in again.stderr
    second = _rows(out)
    assert second == first  # the same numbers: seeded samples, a deterministic engine
    refused = _sweep(out, "--resume", "--seed", "9")
    assert refused.returncode == 2 and "a different sweep" in refused.stderr
    fresh = _sweep(out)
    assert fresh.returncode == 2 and "already there" in fresh.stderr


def test_a_killed_sweep_resumes_without_flying_a_sample_twice(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    argv = [sys.executable, "-m", "quadlink", "sweep", "--config", str(PAPER), "--vary", "payload=0.8:1.2"]
    argv += [
        "--samples",
        "8",
        "--duration",
        "4",
        "--workers",
        "1",
        "--out",
        str(out),
        "--quiet",
        "--no-figures",
    ]
    proc = subprocess.Popen(
        argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:
        rows = out / "rows.csv"
        deadline = time.monotonic() + 300  # a guard only: the wait is for the first row
        while time.monotonic() < deadline and proc.poll() is None:
            if rows.exists() and len(rows.read_text().splitlines()) >= 2:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the sweep ended before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    before = len(_rows(out))
    assert 1 <= before < 8
    argv_resume = [*argv, "--resume"]
    again = subprocess.run(argv_resume, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert f"{before} already done" in again.stderr
    assert sorted(_rows(out)) == list(range(8))


@pytest.mark.slow
def test_check_fly_agrees_with_quadlink_fly_over_sitl_mock(tmp_path: Path) -> None:
    """Issue 14: the engine's sample against quadlink fly over the embedded sitl_mock fleet in
    lockstep, same payload, wind and link delay (README: agreement within 0.6 % on this machine;
    the check itself allows 20 %)."""
    out = tmp_path / "check"
    argv = [sys.executable, "-m", "quadlink", "sweep", "--config", str(ROOT / "configs" / "formation.yaml")]
    argv += ["--vary", "payload=1.05:1.1", "--vary", "wind_speed_m_s=1:2", "--vary", "delay_s=0.008:0.012"]
    argv += [
        "--samples",
        "1",
        "--duration",
        "20",
        "--check-fly",
        "1",
        "--out",
        str(out),
        "--quiet",
        "--no-figures",
    ]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout + done.stderr
    [r] = json.loads((out / "check_fly.json").read_text())
    assert r["agree"] and r["fly_exit"] == 0, r
    # README: within 0.6 % at three points; twice that, rounded up, here (the check allows 20 %)
    assert all(abs(x - 1.0) <= 0.012 for x in r["ratio"].values()), r["ratio"]
    assert 0.05 < r["fly"]["follower_peak_m"] < 0.5  # the pulse at 10 s was flown and measured


def test_a_misspelt_config_key_is_refused_before_anything_flies(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from quadlink import cli

    out = tmp_path / "nothing"
    argv = [
        "sweep",
        "--config",
        str(PAPER),
        "--vary",
        "gains.position.nope=1:2",
        "--out",
        str(out),
        "--quiet",
    ]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "gains.position.nope: unknown key" in err and err.count("\n") == 1
    assert not out.exists()


def _start(out: Path, workers: str, samples: str) -> subprocess.Popen[str]:
    argv = [sys.executable, "-m", "quadlink", "sweep", "--config", str(PAPER), "--vary", "payload=0.8:1.2"]
    argv += ["--samples", samples, "--duration", "30", "--workers", workers, "--out", str(out)]
    argv += ["--quiet", "--no-figures"]
    return subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )


def _wait_for_rows(proc: subprocess.Popen[str], rows: Path, n: int) -> None:
    deadline = time.monotonic() + 300  # a guard only: the wait is for the rows
    while time.monotonic() < deadline and proc.poll() is None:
        if rows.exists() and len(rows.read_text().splitlines()) >= n + 1:
            return
        time.sleep(0.05)
    raise AssertionError(f"no {n} rows while the sweep ran (exit {proc.poll()})")


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(x) for x in path.read_text().split()] if path.exists() else []


def test_ctrl_c_keeps_the_rows_and_a_lost_worker_is_reported_then_resumed(tmp_path: Path) -> None:
    out = tmp_path / "interrupted"
    proc = _start(out, "2", samples="24")
    try:
        _wait_for_rows(proc, out / "rows.csv", 1)
        os.kill(proc.pid, signal.SIGINT)  # the parent only, as a terminal's Ctrl-C reaches it first
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and "INTERRUPTED" in err, err
    kept = len(_rows(out))
    assert 1 <= kept < 24
    # resumed, and a worker killed in the middle of a batch: its samples are reported, not lost
    resume = [sys.executable, "-m", "quadlink", "sweep", "--config", str(PAPER), "--vary", "payload=0.8:1.2"]
    resume += ["--samples", "24", "--duration", "30", "--workers", "2", "--out", str(out), "--quiet"]
    resume += ["--no-figures", "--resume"]
    proc = subprocess.Popen(
        resume, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        _wait_for_rows(proc, out / "rows.csv", kept + 1)
        workers = _children(proc.pid)
        assert workers, "no worker processes"
        os.kill(workers[0], signal.SIGKILL)
        _, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 1 and "could not be flown" in err, err
    with (out / "failures.csv").open(encoding="utf-8") as f:
        failed = list(csv.DictReader(f))
    assert failed and all("worker process died" in r["reason"] for r in failed), failed
    done = subprocess.run(resume, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert sorted(_rows(out)) == list(range(24))


def test_the_stable_region_ends_at_a_bin_nothing_was_flown_in() -> None:
    from quadlink.sweep.study import stable_region

    x = np.array([0.05, 0.15, 0.25, 0.95])  # bins 3-8 empty
    ok = np.array([True, True, True, False])
    region = stable_region(x, ok, np.linspace(0.0, 1.0, 11))
    assert region["lo"] == 0.0 and region["hi"] == pytest.approx(0.3)


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        (["--seed", "-1"], "--seed: expected a whole number"),
        (["--check-fly", "1", "--vary", "dead_time_s=0.05:0.1"], "nothing alike to compare"),
    ],
)
def test_more_mistakes_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], says: str
) -> None:
    from quadlink import cli

    argv = [
        "sweep",
        "--config",
        str(PAPER),
        "--vary",
        "payload=0.9:1.1",
        "--out",
        str(tmp_path / "x"),
        *extra,
    ]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert says in err and err.count("\n") == 1


def test_a_new_sweep_does_not_write_into_another_s_rows(tmp_path: Path) -> None:
    out = tmp_path / "old"
    out.mkdir()
    (out / "rows.csv").write_text("sample,payload\n0,1.0\n")
    done = _sweep(out)
    assert done.returncode == 2 and "no sweep.json" in done.stderr
    assert (out / "rows.csv").read_text() == "sample,payload\n0,1.0\n"


def test_the_study_page_opens_in_a_real_browser(tmp_path: Path) -> None:
    """index.html as a user opens it (Debian's chromium): the share, the outcome table, and
    every figure decoded (an image the page names but cannot load has naturalWidth 0)."""
    import shutil

    from playwright.sync_api import sync_playwright

    chromium = os.environ.get("QUADLINK_CHROMIUM") or shutil.which("chromium")
    if not chromium:
        pytest.fail("needs Debian's chromium: apt-get install chromium (.ci/run does)")
    out = tmp_path / "page"
    done = _sweep(out, "--workers", "1")
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
        try:
            page = browser.new_page()
            page.goto((out / "index.html").as_uri())
            share = page.inner_text("#share")
            assert share == f"{100 * summary['within_tolerance_share']:.1f} %"
            assert page.inner_text("#outcomes").split() == [
                *summary["outcomes"],
                *map(str, summary["outcomes"].values()),
            ]
            widths = page.eval_on_selector_all(
                "img", "imgs => imgs.map(i => i.complete ? i.naturalWidth : 0)"
            )
            assert len(widths) == 3 and all(w > 100 for w in widths), widths
        finally:
            browser.close()
