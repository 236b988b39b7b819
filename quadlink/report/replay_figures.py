"""Figures of a replayed flight, after the paper's Fig. 5-10, drawn from a ``Replay``.

Every array of a ``Replay`` may be empty: a panel without data is left out, and a figure
with nothing to draw is not written at all, so ``draw`` returns only the files it wrote.
Angles are drawn in degrees, positions in metres, errors in mm or m (the label says which).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from numpy.typing import NDArray

from quadlink.report.replay_result import Array, Replay, VehicleTrack, WhatIfVehicle

MAX_POINTS = 5000  # per drawn line: a 30-min log at 50 Hz has 90k samples per vehicle
AXIS = ("x", "y", "z")
EULER = ("roll", "pitch", "yaw")
# Modes a reader looks for at a glance get fixed colours; any other mode takes the next free one.
MODE_COLOURS = {
    "OFFBOARD": "tab:green",
    "GUIDED": "tab:green",
    "GUIDED_NOGPS": "tab:olive",
    "AUTO.LOITER": "tab:blue",
    "LOITER": "tab:blue",
    "AUTO.LAND": "tab:orange",
    "LAND": "tab:orange",
    "AUTO.RTL": "tab:red",
    "RTL": "tab:red",
    "AUTO.TAKEOFF": "tab:purple",
}
_SPARE_COLOURS = ("tab:cyan", "tab:pink", "tab:brown", "tab:gray", "gold", "navy", "teal", "salmon")


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ---------------------------------------------------------------- data shaping


def decimate_indices(y: Array, limit: int = MAX_POINTS) -> NDArray[np.intp]:
    """Indices (sorted, into axis 0 of y (m,) or (m, k)) of at most ~limit samples to draw.

    Min/max per bucket, not a plain stride: a one-sample spike (a dropped setpoint, a mode
    switch transient) survives thinning. The indices of all k columns are merged, so the
    columns stay on one shared time base (a 3-D path stays a path)."""
    m = len(y)
    if m <= limit:
        return np.arange(m)
    cols = np.asarray(y, dtype=np.float64).reshape(m, -1)
    buckets = max(1, limit // (2 * cols.shape[1]))
    size = -(-m // buckets)
    # Padding with the last sample keeps every bucket full; a pick in the pad maps to m - 1,
    # which holds the same value.
    pad = np.concatenate([cols, np.repeat(cols[-1:], buckets * size - m, axis=0)])
    blocks = pad.reshape(buckets, size, cols.shape[1])
    base = (np.arange(buckets) * size)[:, None]
    picks = [base + blocks.argmin(axis=1), base + blocks.argmax(axis=1), np.array([0, m - 1])]
    return np.unique(np.minimum(np.concatenate([p.ravel() for p in picks]), m - 1))


def _series(t: Array, y: Array) -> tuple[Array, Array]:
    """(t (p,), y (p, k)) cut to a common length and decimated for drawing; p may be 0."""
    t = np.asarray(t, dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64)
    y = y.reshape(len(y), -1) if y.size else np.zeros((0, 1))
    n = min(len(t), len(y))
    t, y = t[:n], y[:n]
    idx = decimate_indices(y)
    return t[idx], y[idx]


def _break_wraps(t: Array, y_deg: Array) -> tuple[Array, Array]:
    """(t, y) of an angle [deg] with a NaN sample where it wraps past +-180, so the line
    breaks there instead of crossing the whole axis."""
    if len(y_deg) < 2:
        return t, y_deg
    jumps = np.flatnonzero(np.abs(np.diff(y_deg)) > 180.0) + 1
    return np.insert(t, jumps, t[jumps]), np.insert(y_deg, jumps, np.nan)


def _colour(i: int) -> str:
    return f"C{i % 10}"


def _width(v: VehicleTrack) -> float:
    return 2.2 if v.role == "leader" else 1.0


def _label(v: VehicleTrack) -> str:
    return f"{v.name} ({v.role})" if v.role != "vehicle" else v.name


def _has(v: VehicleTrack, attr: str) -> bool:
    return len(np.asarray(getattr(v, attr))) > 0


def _last_time(v: VehicleTrack) -> float | None:
    """The vehicle's last sample time of any kind [s], None when it has none."""
    ends = [float(np.nanmax(a)) for a in (v.t, v.att_t, v.err_t, v.sp_t) if np.isfinite(a).any()]
    return max(ends) if ends else None


def _outside_legend(ax: Any, **kw: Any) -> None:
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, **kw)


# ---------------------------------------------------------------- figures of a replay


def trajectory_3d(replay: Replay, path: Path) -> Path | None:
    """Every vehicle's world ENU track [m]; leader bold, o at the start, s at the end."""
    drawn = [(i, v) for i, v in enumerate(replay.vehicles) if np.isfinite(v.pos_enu).all(axis=-1).any()]
    if not drawn:
        return None
    fig = plt.figure(figsize=(8, 6.5))
    ax = fig.add_subplot(projection="3d")
    for i, v in drawn:
        _, p = _series(v.t if len(v.t) else np.arange(len(v.pos_enu), dtype=np.float64), v.pos_enu)
        ok = p[np.isfinite(p).all(axis=1)]
        if not len(ok):
            continue
        c = _colour(i)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=c, lw=_width(v), label=_label(v))
        ax.scatter(*ok[0], color=c, marker="o", s=25)
        ax.scatter(*ok[-1], color=c, marker="s", s=25)
    _equalish(ax, np.concatenate([v.pos_enu for _, v in drawn]))
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_zlabel("z up [m]")
    ax.set_title(f"Formation trajectory (o start, s end)\n{replay.title}", fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    return _save(fig, path)


def _equalish(ax: Any, p: Array) -> None:
    """Box aspect matching the data's extents, so a circle looks round, but no axis thinner
    than a quarter of the widest: a formation at constant height would otherwise be a sheet."""
    p = p[np.isfinite(p).all(axis=1)]
    span = np.ptp(p, axis=0)
    widest = max(float(span.max()), 1e-3)
    ax.set_box_aspect(tuple(np.maximum(span, 0.25 * widest)))


def position(replay: Replay, path: Path) -> Path | None:
    """x/y/z [m] vs time, one line per vehicle, on 3 stacked axes."""
    drawn = [(i, v) for i, v in enumerate(replay.vehicles) if _has(v, "t") and _has(v, "pos_enu")]
    if not drawn:
        return None
    fig, axes = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
    for i, v in drawn:
        t, p = _series(v.t, v.pos_enu)
        for j, ax in enumerate(axes):
            # the leader on top: it is the reference the followers are read against
            z = 3 if v.role == "leader" else 2
            ax.plot(t, p[:, j], color=_colour(i), lw=0.6 + 0.5 * _width(v), zorder=z, label=_label(v))
    for j, ax in enumerate(axes):
        ax.set_ylabel(f"{AXIS[j]} [m]")
        ax.grid(alpha=0.3)
    axes[0].set_title("Position, world ENU")
    _outside_legend(axes[0])
    axes[-1].set_xlabel(replay.time_label)
    return _save(fig, path)


def _err_unit(groups: Sequence[VehicleTrack]) -> tuple[float, str]:
    """Scale and unit of an error column: mm while every error stays under half a metre."""
    worst = [np.nanmax(np.abs(v.err)) for v in groups if np.isfinite(v.err).any()]
    return (1000.0, "mm") if not worst or max(worst) < 0.5 else (1.0, "m")


def errors(replay: Replay, path: Path) -> Path | None:
    """Leader tracking error xi_d - xi per axis (left) and follower formation errors (right)."""
    have = [(i, v) for i, v in enumerate(replay.vehicles) if _has(v, "err_t") and _has(v, "err")]
    columns = [
        ("Leader tracking error xi_d - xi", [(i, v) for i, v in have if v.role == "leader"]),
        ("Formation errors", [(i, v) for i, v in have if v.role != "leader"]),
    ]
    columns = [(title, group) for title, group in columns if group]
    if not columns:
        return None
    fig, axes = plt.subplots(3, len(columns), figsize=(6 * len(columns) + 2, 6.5), sharex=True, squeeze=False)
    for c, (title, group) in enumerate(columns):
        scale, unit = _err_unit([v for _, v in group])
        for i, v in group:
            t, e = _series(v.err_t, v.err)
            for j in range(3):
                axes[j][c].plot(t, scale * e[:, j], color=_colour(i), lw=0.8, label=v.name)
        for j in range(3):
            axes[j][c].set_ylabel(f"e_{AXIS[j]} [{unit}]")
            axes[j][c].grid(alpha=0.3)
        axes[0][c].set_title(title)
        axes[-1][c].set_xlabel(replay.time_label)
    _outside_legend(axes[0][-1])
    if len(columns) > 1:
        axes[0][0].legend(fontsize=7)
    return _save(fig, path)


def _angles(ax: Any, t: Array, deg: Array, j: int, **kw: Any) -> None:
    """One Euler angle [deg]; yaw is broken at its +-180 wrap instead of drawn across it."""
    t, y = _break_wraps(t, deg[:, j]) if j == 2 else (t, deg[:, j])
    ax.plot(t, y, **kw)


def attitude(replay: Replay, path: Path) -> Path | None:
    """Roll/pitch/yaw [deg]: reported solid, setpoints sent dashed in the vehicle's colour."""
    drawn = [(i, v) for i, v in enumerate(replay.vehicles) if _has(v, "euler") or _has(v, "sp_euler")]
    if not drawn:
        return None
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    for i, v in drawn:
        t, e = _series(v.att_t, np.degrees(v.euler))
        ts, s = _series(v.sp_t, np.degrees(v.sp_euler))
        for j, ax in enumerate(axes):
            if len(t) and e.shape[1] > j:
                _angles(ax, t, e, j, color=_colour(i), lw=0.9)
            if len(ts) and s.shape[1] > j:
                _angles(ax, ts, s, j, color=_colour(i), lw=0.9, ls="--", alpha=0.8)
    for j, ax in enumerate(axes):
        ax.set_ylabel(f"{EULER[j]} [deg]")
        ax.grid(alpha=0.3)
    handles = [Line2D([], [], color=_colour(i), lw=1.5, label=v.name) for i, v in drawn]
    handles += [
        Line2D([], [], color="k", lw=0.9, label="reported"),
        Line2D([], [], color="k", lw=0.9, ls="--", label="setpoint sent"),
    ]
    _outside_legend(axes[0], handles=handles)
    axes[0].set_title("Attitude, ENU/FLU Euler ZYX")
    axes[-1].set_xlabel(replay.time_label)
    return _save(fig, path)


def thrust(replay: Replay, path: Path) -> Path | None:
    """Normalized thrust setpoints (0..1) sent to each vehicle."""
    drawn = [(i, v) for i, v in enumerate(replay.vehicles) if _has(v, "sp_t") and _has(v, "sp_thrust")]
    if not drawn:
        return None
    fig, ax = plt.subplots(figsize=(9, 3.8))
    for i, v in drawn:
        t, u = _series(v.sp_t, v.sp_thrust)
        ax.plot(t, u[:, 0], color=_colour(i), lw=0.8, label=v.name)
    ax.set_ylabel("thrust setpoint [0..1]")
    ax.set_xlabel(replay.time_label)
    ax.set_title("Normalized thrust sent")
    ax.grid(alpha=0.3)
    _outside_legend(ax)
    return _save(fig, path)


def _mode_spans(v: VehicleTrack) -> list[tuple[float, float, str]]:
    """(start [s], width [s], mode) per mode change; the last lasts to the last sample."""
    changes = sorted((float(t), str(m)) for t, m in v.modes if np.isfinite(t))
    if not changes:
        return []
    last = _last_time(v)
    end = max(changes[-1][0], last if last is not None else changes[-1][0])
    stops = [t for t, _ in changes[1:]] + [end]
    return [(t, stop - t, m) for (t, m), stop in zip(changes, stops, strict=True)]


def _mode_colours(names: Sequence[str]) -> dict[str, str]:
    spare = iter(_SPARE_COLOURS * (1 + len(names) // len(_SPARE_COLOURS)))
    return {n: MODE_COLOURS.get(n) or next(spare) for n in dict.fromkeys(names)}


def modes(replay: Replay, path: Path) -> Path | None:
    """One row per vehicle, a coloured span per flight mode, labelled where it is wide enough."""
    rows = [(v, _mode_spans(v)) for v in replay.vehicles]
    rows = [(v, spans) for v, spans in rows if spans]
    if not rows:
        return None
    colours = _mode_colours([m for _, spans in rows for _, _, m in spans])
    t0 = min(s[0][0] for _, s in rows)
    t1 = max(s[-1][0] + s[-1][1] for _, s in rows)
    total = max(t1 - t0, 1e-9)
    fig, ax = plt.subplots(figsize=(10, 0.9 + 0.5 * len(rows)))
    for r, (_, spans) in enumerate(rows):
        # a zero-width span (a mode seen only at the very end) still shows as a sliver
        bars = [(t, max(w, total * 2e-3)) for t, w, _ in spans]
        ax.broken_barh(bars, (r - 0.4, 0.8), facecolors=[colours[m] for _, _, m in spans], edgecolor="w")
        for t, w, m in spans:
            if w > 0.06 * total:
                ax.text(t + w / 2, r, m, ha="center", va="center", fontsize=7, clip_on=True)
    ax.set_yticks(range(len(rows)), [v.name for v, _ in rows])
    ax.set_ylim(len(rows) - 0.5, -0.5)
    ax.set_xlim(t0, t0 + total)
    ax.set_xlabel(replay.time_label)
    ax.set_title("Flight modes")
    ax.grid(alpha=0.3, axis="x")
    handles = [Line2D([], [], color=c, lw=6, label=m) for m, c in colours.items()]
    _outside_legend(ax, handles=handles)
    return _save(fig, path)


FIGURES: tuple[tuple[str, Callable[[Replay, Path], Path | None]], ...] = (
    ("trajectory_3d.png", trajectory_3d),
    ("position.png", position),
    ("errors.png", errors),
    ("attitude.png", attitude),
    ("thrust.png", thrust),
    ("modes.png", modes),
)


def draw(replay: Replay, out: Path) -> list[Path]:
    """Write the figures that have data as PNGs into out; returns the paths written, in order."""
    out.mkdir(parents=True, exist_ok=True)
    written = [fn(replay, out / name) for name, fn in FIGURES]
    return [p for p in written if p is not None]


# ---------------------------------------------------------------- what-if


def _whatif_len(w: WhatIfVehicle) -> int:
    """Ticks with every series present: a re-run that stopped early is compared where it ran."""
    return min(len(w.t), len(w.euler_flown), len(w.euler_new), len(w.thrust_flown), len(w.thrust_new))


def _whatif_block(axes: Sequence[Any], w: WhatIfVehicle, labels: tuple[str, str]) -> None:
    """Roll, pitch [deg] and thrust of one vehicle on 3 axes; new - flown on a twin axis, grey."""
    n = _whatif_len(w)
    flown = np.column_stack([np.degrees(w.euler_flown[:n, :2]), w.thrust_flown[:n]])
    new = np.column_stack([np.degrees(w.euler_new[:n, :2]), w.thrust_new[:n]])
    t = np.asarray(w.t[:n], dtype=np.float64)
    idx = decimate_indices(np.column_stack([flown, new - flown]))
    t, flown, new = t[idx], flown[idx], new[idx]
    units = ("roll [deg]", "pitch [deg]", "thrust [0..1]")
    for j, ax in enumerate(axes):
        ax.plot(t, flown[:, j], color="C0", lw=0.9, label=labels[0])
        ax.plot(t, new[:, j], color="C1", lw=0.9, ls="--", label=labels[1])
        twin = ax.twinx()
        twin.plot(t, new[:, j] - flown[:, j], color="0.5", lw=0.6, alpha=0.8, label="difference")
        twin.set_ylabel("Δ", color="0.4", fontsize=8)
        twin.tick_params(axis="y", labelsize=7, colors="0.4")
        # the zero line keeps 0 in range: a constant difference would otherwise get an axis
        # of +-1e-14 around it, labelled by an offset
        twin.axhline(0.0, color="0.5", lw=0.4, ls=":")
        ax.set_ylabel(units[j], fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_title(w.name, fontsize=9)
    axes[-1].set_xlabel("mission time [s]", fontsize=8)


def draw_whatif(vehicles: list[WhatIfVehicle], label_flown: str, label_new: str, out: Path) -> Path:
    """``whatif.png`` in out: commanded roll, pitch [deg] and thrust as flown vs re-computed,
    and their difference (grey, right axis); one block of 3 panels per vehicle, in a grid of up
    to 3 columns. Vehicles without samples are left out; with none, the page says so."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "whatif.png"
    drawn = [w for w in vehicles if _whatif_len(w) > 0]
    if not drawn:
        fig, ax = plt.subplots(figsize=(6, 2))
        ax.text(0.5, 0.5, "no setpoints to compare", ha="center", va="center")
        ax.axis("off")
        return _save(fig, path)
    cols = 1 if len(drawn) == 1 else 2 if len(drawn) <= 4 else 3
    blocks = -(-len(drawn) // cols)
    fig, axes = plt.subplots(3 * blocks, cols, figsize=(5.5 * cols, 5.2 * blocks), squeeze=False)
    for k, w in enumerate(drawn):
        b, c = divmod(k, cols)
        _whatif_block([axes[3 * b + j][c] for j in range(3)], w, (label_flown, label_new))
    for k in range(len(drawn), blocks * cols):
        b, c = divmod(k, cols)
        for j in range(3):
            axes[3 * b + j][c].axis("off")
    handles = [
        Line2D([], [], color="C0", lw=0.9, label=label_flown),
        Line2D([], [], color="C1", lw=0.9, ls="--", label=label_new),
        Line2D([], [], color="0.5", lw=0.6, label="new - flown (right axis)"),
    ]
    axes[0][0].legend(handles=handles, fontsize=7, loc="upper right")
    return _save(fig, path)
