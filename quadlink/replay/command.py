"""``quadlink replay LOG...``: read, measure, draw, play back, or re-run a flight log."""

from __future__ import annotations

import math
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from quadlink.config.scenario import Scenario, load_gains, load_scenario
from quadlink.fly.record import follower_errors, leader_errors
from quadlink.logs.flightlog import FlightLog
from quadlink.report.jsonfile import write_json
from quadlink.report.metrics import format_table, summary_rows
from quadlink.report.progress import ProgressLine
from quadlink.report.replay_result import Replay, VehicleTrack

from ..errors import QuadlinkError
from . import measure, whatif
from .load import read_logs
from .rebuild import rebuild
from .rebuilt import Member, RebuiltFlight

Log = Callable[[str], None]
MAX_TEXT_LINES = 20  # warnings printed on the console
MAX_TEXT_ROWS = 300  # texts shown in index.html (metrics.json has them all)


def run(
    logs: list[str],
    *,
    config: str | None,
    out: Path,
    play: str | None = None,
    speed: float = 1.0,
    what_if_path: str | None = None,
    quiet: bool = False,
    view_at: tuple[str, int] | None = None,
) -> int:
    """view_at: (host, port) to serve the log in the fleet view instead of drawing figures."""

    def log(msg: str) -> None:
        print(msg, file=sys.stderr)

    def step(msg: str) -> None:
        if not quiet:
            log(msg)

    s = load_scenario(config) if config else None
    gains = load_gains(what_if_path) if what_if_path else None
    if what_if_path and s is None:
        raise QuadlinkError(
            f"--what-if {what_if_path}: expected --config too "
            "(the re-run needs the flight's reference and formation)"
        )
    started = time.monotonic()
    flog = read_logs(logs)
    log(
        f"quadlink replay: {', '.join(flog.paths)}: {flog.format}, {len(flog.vehicles)} vehicle(s), "
        f"{int(flog.stats.get('messages', 0))} messages in {time.monotonic() - started:.2f} s"
    )
    for p in flog.problems:
        log(f"  warning: {p}")
    if play is not None:
        return _play(flog, play, speed, quiet, log)
    f = rebuild(flog, s)
    doc = measure.metrics(f, s)
    _make_dir(out)
    log(f"quadlink replay: writing to {out}/")
    extra_tables = {"link": measure.link_rows(doc), "modes [s]": measure.mode_rows(doc)}
    if gains is not None and s is not None:
        doc["what_if"] = _what_if(f, s, gains, what_if_path or "", out, log, quiet)
        extra_tables["what-if"] = whatif.summary_rows(doc["what_if"]["vehicles"])
    write_json(out / "metrics.json", doc)
    table = summary_rows(doc) if _has_errors(doc) else track_rows(f)
    print(format_table(table))
    for name, rows in extra_tables.items():
        print(f"\n{name}:")
        print(format_table(rows))
    loud = measure.text_rows(doc, max_severity=4)[1:]
    if loud:
        print("\nwarnings and failsafes the vehicles reported (STATUSTEXT):")
        for row in loud[:MAX_TEXT_LINES]:
            print(f"  t = {row[0]:>8} s  {row[1]}: {row[2]}: {row[3]}")
        if len(loud) > MAX_TEXT_LINES:
            print(f"  ... and {len(loud) - MAX_TEXT_LINES} more in metrics.json")
    if view_at is not None:
        return _serve_view(f, s, doc, view_at, log)
    extra_tables["messages (STATUSTEXT)"] = measure.text_rows(doc)[: MAX_TEXT_ROWS + 1]
    step("quadlink replay: drawing the figures")
    figures, index = _draw(f, s, doc, out, table, extra_tables)
    print(f"OK: metrics {out / 'metrics.json'}, {len(figures)} figures, report {index}")
    return 0


def _draw(
    f: RebuiltFlight,
    s: Scenario | None,
    doc: dict[str, Any],
    out: Path,
    table: list[list[str]],
    extra_tables: dict[str, list[list[str]]],
) -> tuple[list[Path], Path]:
    from quadlink.report.html import write_index
    from quadlink.report.replay_figures import draw

    view = _view(f, s, doc)
    figures = draw(view, out)
    if "what_if" in doc:
        figures.append(out / "whatif.png")
    return figures, write_index(out, view, table, figures, extra_tables)


def flight_report(tlog: Path, s: Scenario, out: Path) -> Path:
    """``quadlink fly``'s report of the flight it just flew: what ``quadlink replay LOG
    --config`` writes (metrics, figures, index.html) into out, quietly. Its index.html."""
    flog = read_logs([str(tlog)])
    f = rebuild(flog, s)
    doc = measure.metrics(f, s)
    _make_dir(out)
    write_json(out / "metrics.json", doc)
    table = summary_rows(doc) if _has_errors(doc) else track_rows(f)
    extra_tables = {
        "link": measure.link_rows(doc),
        "modes [s]": measure.mode_rows(doc),
        "messages (STATUSTEXT)": measure.text_rows(doc)[: MAX_TEXT_ROWS + 1],
    }
    return _draw(f, s, doc, out, table, extra_tables)[1]


def _serve_view(
    f: RebuiltFlight, s: Scenario | None, doc: dict[str, Any], at: tuple[str, int], log: Log
) -> int:
    """``--view``: the log in the fleet view, with a time slider, until Ctrl-C."""
    from quadlink.view.local import serve_forever

    from .view import view_messages

    messages = view_messages(_view(f, s, doc), f, s, doc)
    return serve_forever(messages, at, log, "quadlink replay")


def _make_dir(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise QuadlinkError(f"--out {out}: cannot create the folder: {exc.strerror or exc}") from None


def _has_errors(doc: dict[str, Any]) -> bool:
    return any("steady_mean_norm_m" in v for v in doc["vehicles"].values())


def track_rows(f: RebuiltFlight) -> list[list[str]]:
    """Per vehicle, what its track says without a reference: span, path, speed, tilt."""
    rows = [
        ["vehicle", "role", "sysid", "samples", "span [s]", "path [m]", "max speed [m/s]", "max tilt [deg]"]
    ]
    for m in f.members:
        tr = m.track
        if len(tr.t) < 2:
            rows.append([m.name, m.role, str(m.sysid), str(len(tr.t)), "-", "-", "-", "-"])
            continue
        pos, vel = np.array(tr.pos), np.array(tr.vel)
        rows.append(
            [
                m.name,
                m.role,
                str(m.sysid),
                str(len(tr.t)),
                f"{tr.t[-1] - tr.t[0]:.1f}",
                f"{float(np.sum(np.linalg.norm(np.diff(pos, axis=0), axis=1))):.1f}",
                f"{float(np.max(np.linalg.norm(vel, axis=1))):.2f}",
                _max_deg(tr.tilt),
            ]
        )
    return rows


def _max_deg(angles: list[float]) -> str:
    a = np.array(angles, dtype=np.float64)
    return "-" if not np.any(np.isfinite(a)) else f"{math.degrees(float(np.nanmax(a))):.1f}"


# ---------------------------------------------------------------------- figures' input
def _view(f: RebuiltFlight, s: Scenario | None, doc: dict[str, Any]) -> Replay:
    vehicles = [_vehicle_view(f, s, m) for m in f.members]
    label = "mission time [s]" if f.mission_clock else "log time [s]"
    return Replay(", ".join(Path(p).name for p in f.log.paths), label, vehicles, doc, list(f.log.problems))


def _vehicle_view(f: RebuiltFlight, s: Scenario | None, m: Member) -> VehicleTrack:
    v = m.log
    kin, att, sent = v.kinematic, v.attitude, v.sent
    vt = VehicleTrack(m.name, m.role, m.sysid)
    vt.t = f.sample_time(m, kin.t_s, kin.stamp_ms)
    vt.pos_enu = m.origin_enu + kin.pos_local_enu
    vt.vel_enu = kin.vel_enu
    vt.att_t = f.sample_time(m, att.t_s, att.stamp_ms)
    vt.euler = att.euler_enu_flu
    # quadlink's setpoints echo the vehicle's stamps; anyone else's carry their own clock (or 0)
    ours = f.log.quadlink is not None and bool(f.log.quadlink.world)
    vt.sp_t = f.sample_time(m, sent.t_s, sent.stamp_ms) if ours else f.to_track_time(sent.t_s, m)
    vt.sp_euler, vt.sp_thrust = sent.euler_enu_flu, sent.thrust
    if sent.t_s.size == 0 and v.target.t_s.size:
        tg = v.target
        vt.sp_t, vt.sp_euler, vt.sp_thrust = (
            f.sample_time(m, tg.t_s, tg.stamp_ms),
            tg.euler_enu_flu,
            tg.thrust,
        )
    starts = f.to_track_time(np.array([t for t, _mode in v.modes], dtype=np.float64), m)
    vt.modes = [(float(t), mode) for t, (_tl, mode) in zip(starts, v.modes, strict=True)]
    vt.err_t, vt.err = _errors(f, s, m)
    return vt


def _errors(f: RebuiltFlight, s: Scenario | None, m: Member) -> tuple[np.ndarray, np.ndarray]:
    if s is None or not f.mission_clock:
        return measure.logged_errors(f, m)
    if m.role == "leader":
        shift = (
            np.array([0.0, 0.0, s.flight.takeoff_altitude_m]) if s.flight.start == "takeoff" else np.zeros(3)
        )
        return leader_errors(s, m.track, shift, f.reference(s))
    t, err, _rows = follower_errors(s, f.members[0].track, m.track, m.index - 1, m.join, f.frame_yaw)
    return t, err


# ---------------------------------------------------------------------- what-if
def _what_if(
    f: RebuiltFlight, s: Scenario, gains: Any, label: str, out: Path, log: Log, quiet: bool
) -> dict[str, Any]:
    gain_set, profile = gains
    log(f"quadlink replay: what-if: {len(f.members)} vehicle(s) re-run with the gains of {label} ({profile})")

    with ProgressLine(lambda done, total, _: f"  {done:.0f} / {total:.0f} ticks re-run", quiet=quiet) as bar:
        vehicles = whatif.what_if(f, s, gain_set, progress=bar.update)
    from quadlink.report.replay_figures import draw_whatif

    draw_whatif(vehicles, f"flown ({s.gains_profile})", f"what-if ({profile})", out)
    return {
        "gains_file": label,
        "gains": profile,
        "flown_with": s.gains_profile,
        "vehicles": whatif.summary(vehicles),
    }


# ---------------------------------------------------------------------- playback
def _check_host(url: str) -> None:
    """A UDP or TCP URL's host must resolve: pymavlink would retry the lookup on every packet."""
    parts = url.split(":")
    if parts[0] not in ("udpout", "udpin", "udp", "tcp", "tcpin", "udpbcast") or len(parts) < 3:
        return
    try:
        socket.getaddrinfo(parts[1], None)
    except OSError as exc:
        raise QuadlinkError(f"--play {url}: cannot resolve the host {parts[1]!r}: {exc}") from None


def _play(flog: FlightLog, url: str, speed: float, quiet: bool, log: Log) -> int:
    if flog.format != "tlog":
        raise QuadlinkError(f"--play: expected a .tlog (MAVLink packets to send), got a {flog.format} log")
    from quadlink.logs.tlog import read_tlog
    from quadlink.replay.playback import play

    _check_host(url)

    packets = [p for path in flog.paths for p in read_tlog(path, []).packets()]
    sysids = set(flog.vehicles)
    log(f"quadlink replay: playing the messages of system(s) {sorted(sysids)} onto {url} at {speed:g}x")
    with ProgressLine(lambda done, total, _: f"  {done:7.1f} / {total:.1f} s of the log", quiet=quiet) as bar:
        stats = play(packets, url, speed=speed, sysids=sysids, progress=bar.update)
    print(f"OK: played {stats.packets} packets ({stats.seconds:.1f} s) onto {url}")
    return 0
