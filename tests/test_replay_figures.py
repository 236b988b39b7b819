"""quadlink replay's figures and report page, from synthetic replays: full, sparse, and empty."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from quadlink.report import replay_figures as figures
from quadlink.report.html import write_index
from quadlink.report.replay_result import Replay, VehicleTrack, WhatIfVehicle

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ALL = {"trajectory_3d.png", "position.png", "errors.png", "attitude.png", "thrust.png", "modes.png"}


def _track(
    name: str, role: str, sysid: int, offset: tuple[float, float, float], n: int = 600
) -> VehicleTrack:
    """A vehicle circling at 20 Hz for n samples, offset [m] from the leader's circle."""
    t = np.arange(n) / 20.0
    w = 2 * np.pi / 20.0
    pos = np.column_stack([5 * np.cos(w * t), 5 * np.sin(w * t), np.full(n, 2.0)]) + offset
    yaw = np.angle(np.exp(1j * (w * t + np.pi / 2)))  # wraps at +-pi: the figure breaks it there
    euler = np.column_stack([0.05 * np.sin(t), 0.04 * np.cos(t), yaw])
    err = 0.02 * np.column_stack([np.sin(t), np.cos(t), np.sin(2 * t)])
    return VehicleTrack(
        name=name,
        role=role,
        sysid=sysid,
        t=t,
        pos_enu=pos,
        vel_enu=np.gradient(pos, axis=0) * 20.0,
        att_t=t,
        euler=euler,
        err_t=t,
        err=err,
        sp_t=t[::2],
        sp_euler=euler[::2] + 0.01,
        sp_thrust=0.5 + 0.02 * np.sin(t[::2]),
        modes=[(0.0, "AUTO.LOITER"), (3.0, "OFFBOARD"), (25.0, "AUTO.LAND")],
    )


def _formation() -> Replay:
    vehicles = [
        _track("leader", "leader", 1, (0.0, 0.0, 0.0)),
        _track("f1", "follower", 2, (-2.0, 1.0, 0.0)),
        _track("f2", "follower", 3, (-2.0, -1.0, 0.0)),
    ]
    return Replay("flight.tlog", "mission time [s]", vehicles, {}, ["sysid 2: 3 gaps > 0.5 s"])


def _positions_only() -> Replay:
    full = _track("v1", "vehicle", 1, (0.0, 0.0, 0.0))
    v = VehicleTrack("v1", "vehicle", 1, t=full.t, pos_enu=full.pos_enu)
    return Replay("bare.tlog", "log time [s]", [v], {})


def _check_png(path: Path, lo: int = 200, hi: int = 4000) -> None:
    assert path.is_file() and path.stat().st_size > 1000, path
    assert path.read_bytes()[:8] == PNG_MAGIC, path
    img = mpimg.imread(path)
    h, w = img.shape[:2]
    assert lo <= h <= hi and lo <= w <= hi, (path.name, img.shape)


def test_a_formation_with_everything_draws_every_figure(tmp_path: Path) -> None:
    paths = figures.draw(_formation(), tmp_path)
    assert {p.name for p in paths} == ALL
    assert all(p.parent == tmp_path for p in paths)
    for p in paths:
        _check_png(p)


def test_positions_only_skips_errors_attitude_thrust_and_modes(tmp_path: Path) -> None:
    paths = figures.draw(_positions_only(), tmp_path)
    assert {p.name for p in paths} == {"trajectory_3d.png", "position.png"}
    assert sorted(f.name for f in tmp_path.iterdir()) == sorted(p.name for p in paths)
    for p in paths:
        _check_png(p)


def test_an_empty_vehicle_is_left_out_and_nothing_at_all_draws_nothing(tmp_path: Path) -> None:
    r = _formation()
    r.vehicles.append(VehicleTrack("ghost", "follower", 9))
    assert {p.name for p in figures.draw(r, tmp_path / "a")} == ALL
    empty = Replay("empty.tlog", "log time [s]", [VehicleTrack("ghost", "vehicle", 9)], {})
    assert figures.draw(empty, tmp_path / "b") == []
    assert figures.draw(Replay("none.tlog", "log time [s]", [], {}), tmp_path / "c") == []


def test_setpoints_without_telemetry_still_give_attitude_and_thrust(tmp_path: Path) -> None:
    full = _track("v1", "vehicle", 1, (0.0, 0.0, 0.0))
    v = VehicleTrack("v1", "vehicle", 1, sp_t=full.sp_t, sp_euler=full.sp_euler, sp_thrust=full.sp_thrust)
    v.modes = [(1.0, "GUIDED")]  # the only mode lasts to the last setpoint
    paths = figures.draw(Replay("sp.tlog", "log time [s]", [v], {}), tmp_path)
    assert {p.name for p in paths} == {"attitude.png", "thrust.png", "modes.png"}


def test_decimation_keeps_the_peaks_and_bounds_the_points() -> None:
    y = np.zeros((90_000, 3))
    y[12_345, 1] = 7.0
    y[54_321, 2] = -3.0
    idx = figures.decimate_indices(y)
    assert len(idx) <= figures.MAX_POINTS + 2
    assert {0, 12_345, 54_321, 89_999} <= set(idx.tolist())
    assert np.all(np.diff(idx) > 0)
    assert len(figures.decimate_indices(np.zeros(10))) == 10


@pytest.mark.parametrize("count", [1, 7])
def test_whatif_draws_a_grid_of_vehicles(tmp_path: Path, count: int) -> None:
    base = _track("leader", "leader", 1, (0.0, 0.0, 0.0))
    ws = [
        WhatIfVehicle(
            f"v{k}", base.sp_t, base.sp_euler, base.sp_thrust, base.sp_euler * 1.1, base.sp_thrust + 0.01
        )
        for k in range(count)
    ]
    ws.append(
        WhatIfVehicle("empty", np.zeros(0), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0))
    )
    path = figures.draw_whatif(ws, "flown", "k_s = 2", tmp_path)
    assert path == tmp_path / "whatif.png"
    _check_png(path)


def test_whatif_with_nothing_to_compare_still_writes_its_file(tmp_path: Path) -> None:
    _check_png(figures.draw_whatif([], "flown", "new", tmp_path), lo=100)


def test_index_has_the_tables_the_escaped_problems_and_an_img_per_figure(tmp_path: Path) -> None:
    r = _formation()
    r.problems.append("bad mode string <script>alert('x')</script> & more")
    paths = figures.draw(r, tmp_path)
    table = [["vehicle", "rms error [mm]"], ["leader", "12.5"], ["f1", "8.25"]]
    extra = {"link": [["vehicle", "setpoint rate [Hz]"], ["f1", "49.8"]], "modes": [["mode", "time [s]"]]}
    page = write_index(tmp_path, r, table, paths, extra).read_text()
    assert page.startswith("<!DOCTYPE html>")
    for cell in ("vehicle", "rms error [mm]", "leader", "12.5", "8.25", "setpoint rate [Hz]", "49.8"):
        assert f">{cell}</t" in page, cell
    assert "<h2>link</h2>" in page and "<h2>modes</h2>" in page
    assert "<script>" not in page
    assert "&lt;script&gt;alert(&#x27;x&#x27;)&lt;/script&gt; &amp; more" in page
    assert "sysid 2: 3 gaps &gt; 0.5 s" in page
    for p in paths:
        assert f'<img src="{p.name}"' in page
    assert page.count("<img ") == len(paths)
    assert "http" not in page  # self-contained: nothing fetched


def test_index_without_problems_or_figures_has_no_warning_box(tmp_path: Path) -> None:
    page = write_index(tmp_path, _positions_only(), [["vehicle"], ["v1"]], []).read_text()
    assert 'class="warn"' not in page and "<img" not in page
    assert ">v1</td>" in page
