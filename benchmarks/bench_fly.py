"""Speed of ``quadlink fly``'s control tick. Run: python benchmarks/bench_fly.py

The tick's latency (telemetry read -> SET_ATTITUDE_TARGET sent, as quadlink measures it in
metrics.json: median, p99, max) for fleets of growing size flown at 50 Hz in real time
against the embedded sitl_mock fleet (not lockstep, speed-up 1), and the largest fleet one
``quadlink fly`` process holds with p99 under 5 ms and no vehicle lost. Target: at least
50 vehicles.

The quadlink process is pinned to one core and the simulator (its child) to another, so
that each has a core of its own. Two rows of 7 vehicles come first for reference: the
shipped configs/formation.yaml (PX4, lockstep) and, in real time, the personality that the
sweep does not use. Followers sit on a square grid (``--spacing`` m) with the leader in the
middle, in a static formation; no disturbances; the reference climbs slowly from the ground.

The sweep uses the PX4 personality (UDP: a quadlink that falls behind loses old telemetry);
``--personality ardupilot`` flies it over TCP instead, where nothing is dropped and a
quadlink that falls behind reads a backlog of old telemetry.

After the sweep, the gap between the largest size held and the next size flown is halved
until it is small (``--no-bisect`` skips this). A fleet is held when its flight completed,
no vehicle was lost, every vehicle got at least 95 % of its 50 Hz ticks (a loop that falls
behind skips ticks: the tick rate column) and the p99 is under 5 ms.

The latency starts when quadlink's select() returns with the telemetry, so time a packet
waits in the socket while quadlink is busy is not in it. The TIMESYNC column is the whole
loop (telemetry out -> setpoint in) as the vehicles see it, in whole telemetry ticks of the
simulator (4 ms), median and max over the fleet. Over the mission (quadlink's 'mission
started' to its landing): quadlink's CPU time as a share of its core and per control tick
(mission CPU / ticks: idle polling included), and the share of its core that other
processes took. 'preempted' counts quadlink's involuntary context switches over the whole
run: on a shared machine these two columns say how far the figures are from a quiet one's.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pstats
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "configs" / "formation.yaml"
P99_LIMIT_MS = 5.0
TARGET_VEHICLES = 50
MIN_RATE_FRACTION = 0.95  # of the 50 Hz ticks every vehicle must get for the fleet to be held
OUTER_HZ = 50.0
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
RUN_TIMEOUT_EXTRA_S = 300.0  # preflight, landing, and a first run compiling the plant's kernels

# The template of one benchmark flight; fleet_config() fills in the fleet and the rates.
TEMPLATE: dict[str, Any] = {
    "name": "bench-fly",
    "duration_s": 12,
    "controller": "rise",
    "followers_model": "quadrotor",
    "gains": "paper",
    # As configs/formation.yaml: the paper's attitude RISE beside each vehicle. Without it the
    # simulated PX4 flies its own, slower attitude loop, which the paper's gains do not hold.
    "attitude": "companion",
    "rates": {"outer_hz": OUTER_HZ, "attitude_hz": 2000, "plant_hz": 2000},
    "limits": {
        "max_tilt_deg": 45,
        "thrust_min_weight": 0.1,
        "thrust_max_weight": 2.0,
        "geofence_enu_m": {"min": [-30, -30, -1], "max": [30, 30, 30]},
        "min_separation_m": 1.0,
    },
    "airframe": {  # as configs/formation.yaml
        "mass_kg": 0.65,
        "inertia_kg_m2": [7.5e-3, 7.5e-3, 1.3e-2],
        "rotors_reversible": True,
        "airmode": True,
    },
    "reference": {
        "kind": "line",
        "start_enu_m": [0, 0, 0],
        "velocity_enu_m_s": [0, 0, 0.1],
        "yaw_deg": 0,
    },
    "formation": {"kind": "static", "offsets_m": []},
    # No disturbance in the mission. The one step, long after it, only gives the metrics an
    # event: quadlink's event_metrics() fails on an empty event list (zip strict).
    "disturbances": {"preset": "none", "leader_step": {"time_s": 1.0e6, "amplitude_n": 0.001}},
    "flight": {"start": "ground", "prediction": True},
    "world": {"frame": "gps"},
    "timeouts": {"connect_s": 30, "preflight_s": 120},
    "sim": {"mode": "embedded", "personality": "px4", "lockstep": False, "speedup": 1},
    "logging": {"dir": "runs"},
}


@dataclass
class Run:
    label: str
    vehicles: int
    personality: str
    sweep: bool = False  # a fleet size of the sweep (not a reference row)
    error: str = ""
    ticks: int = 0
    median_ms: float | None = None
    p99_ms: float | None = None
    max_ms: float | None = None
    lost: list[str] = field(default_factory=list)
    events: int = 0
    completed: bool = False
    behind_mission: int = 0  # sitl-mock 'falling behind' lines after the whole fleet went offboard
    behind_total: int = 0
    timesync_ms: tuple[float, float] | None = None  # median, max over the fleet
    wall_s: float = 0.0
    duration_s: float = 0.0
    preempted: int | None = None  # quadlink's involuntary context switches: another task took its core
    # in the mission (quadlink's 'mission started' to its landing):
    others_pct: float | None = None  # quadlink's core busy with anything else, % of wall time
    cpu_pct: float | None = None  # quadlink's own CPU time, % of wall time
    cpu_per_tick_us: float | None = None  # quadlink's CPU time per control tick (one vehicle)

    @property
    def rate_hz(self) -> float | None:
        if not self.ticks or not self.duration_s:
            return None
        return self.ticks / (self.vehicles * self.duration_s)

    @property
    def holds(self) -> bool:
        return (
            not self.error
            and self.completed
            and not self.lost
            and self.p99_ms is not None
            and self.p99_ms < P99_LIMIT_MS
            and (self.rate_hz or 0.0) >= MIN_RATE_FRACTION * OUTER_HZ
        )


# ---------------------------------------------------------------------------- configs
def grid_offsets(followers: int, spacing_m: float) -> list[list[float]]:
    """Followers on a square grid around the leader (the centre left free), nearest rings first."""
    k = 0
    while (2 * k + 1) ** 2 - 1 < followers:
        k += 1
    cells = [(i, j) for i in range(-k, k + 1) for j in range(-k, k + 1) if (i, j) != (0, 0)]
    cells.sort(key=lambda c: (max(abs(c[0]), abs(c[1])), math.atan2(c[1], c[0])))
    return [[i * spacing_m, j * spacing_m, 0.0] for i, j in cells[:followers]]


def fleet_config(
    vehicles: int, duration_s: float, plant_hz: float, spacing_m: float, personality: str
) -> dict[str, Any]:
    cfg: dict[str, Any] = json.loads(json.dumps(TEMPLATE))  # a deep copy
    cfg["sim"]["personality"] = personality
    offsets = grid_offsets(vehicles - 1, spacing_m)
    extent = max((max(abs(o[0]), abs(o[1])) for o in offsets), default=0.0) + 10.0
    cfg["name"] = f"bench-fly-{vehicles}"
    cfg["duration_s"] = duration_s
    cfg["rates"].update(attitude_hz=plant_hz, plant_hz=plant_hz)
    cfg["limits"]["geofence_enu_m"] = {"min": [-extent, -extent, -1.0], "max": [extent, extent, 30.0]}
    cfg["formation"]["offsets_m"] = offsets
    return cfg


# ---------------------------------------------------------------------------- cores
def cores() -> tuple[int, int] | None:
    """(quadlink's core, the simulator's core), or None when fewer than two are available."""
    mine = sorted(os.sched_getaffinity(0))
    return (mine[0], mine[1]) if len(mine) >= 2 else None


def _children(pid: int) -> list[int]:
    out = []
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            stat = Path(entry.path, "stat").read_text()
        except OSError:
            continue
        # pid (comm) state ppid ...: comm may hold spaces and parentheses
        if int(stat.rpartition(")")[2].split()[1]) == pid:
            out.append(int(entry.name))
    return out


def _pin_tree(pid: int, core: int, done: set[int]) -> None:
    """Pin every thread of every descendant of pid to core (the simulator quadlink started)."""
    for child in _children(pid):
        try:
            for task in os.listdir(f"/proc/{child}/task"):
                tid = int(task)
                if tid not in done:
                    os.sched_setaffinity(tid, {core})
                    done.add(tid)
        except OSError:
            continue  # gone already
        _pin_tree(child, core, done)


# ---------------------------------------------------------------------------- profiling
# quadlink fly under cProfile timed by CPU time, so that time the process spends preempted
# (this machine may be shared) is not charged to whatever function it was in.
PROFILE_WRAPPER = """
import cProfile, runpy, sys, time
out = sys.argv[1]
sys.argv = ["quadlink", *sys.argv[2:]]
prof = cProfile.Profile(time.process_time)
try:
    prof.runcall(runpy.run_module, "quadlink", run_name="__main__")
except SystemExit as exc:
    code = exc.code
else:
    code = 0
finally:
    prof.dump_stats(out)
raise SystemExit(code)
"""

# (file ending, function): the costs of one control tick and of the loop around it
PROFILED = [
    ("quadlink/fly/mission.py", "_mission", "the mission loop (the rows below: the whole process)"),
    ("quadlink/fly/io.py", "pump", "select + drain every link + Session.handle"),
    ("quadlink/mavlink/link.py", "recv", "one link drained (pymavlink recv_msg loop)"),
    ("pymavlink/dialects/v20/ardupilotmega.py", "decode", "pymavlink: one message decoded"),
    ("quadlink/mavlink/session.py", "handle", "one message taken by the session"),
    ("quadlink/logs/tlog_writer.py", "write", "one .tlog record"),
    ("quadlink/fly/mission.py", "_serve", "one pass over every vehicle"),
    ("quadlink/fly/mission.py", "_on_telemetry", "one vehicle's telemetry handled"),
    ("quadlink/fly/setpoints.py", "control_tick", "one vehicle's control tick"),
    (
        "quadlink/fly/control.py",
        "leader_step",
        "the leader's RISE (the first call loads its compiled kernels)",
    ),
    (
        "quadlink/fly/control.py",
        "follower_step",
        "a follower's ISMC (the first call loads its compiled kernels)",
    ),
    ("quadlink/fly/control.py", "predicted", "a state prediction"),
    ("quadlink/fly/setpoints.py", "_record", "errors + signals logged per tick"),
    ("quadlink/mavlink/codec.py", "attitude_target", "SET_ATTITUDE_TARGET built"),
    ("quadlink/mavlink/link.py", "send", "one message packed and sent"),
    ("quadlink/fly/watch.py", "check", "failsafe watch, per pass of the loop"),
    ("quadlink/fly/failsafe.py", "separation", "pairwise separation, per watch"),
]


def profile_summary(path: Path) -> list[list[str]]:
    stats: dict[Any, Any] = pstats.Stats(str(path)).stats  # type: ignore[attr-defined]
    rows = [["function", "calls", "own [s]", "incl. [s]", "incl. per call [us]", "what"]]
    for ending, name, what in PROFILED:
        hits = [(k, v) for k, v in stats.items() if k[2] == name and k[0].endswith(ending)]
        if not hits:
            continue
        calls = sum(v[1] for _, v in hits)
        own = sum(v[2] for _, v in hits)
        incl = sum(v[3] for _, v in hits)
        per = 1e6 * incl / calls if calls else 0.0
        rows.append(
            [
                f"{ending.rsplit('/', 1)[-1]}:{name}",
                str(calls),
                f"{own:.2f}",
                f"{incl:.2f}",
                f"{per:.0f}",
                what,
            ]
        )
    return rows


# ---------------------------------------------------------------------------- one flight
@dataclass(frozen=True)
class Case:
    label: str
    vehicles: int
    personality: str
    config: Path
    sweep: bool = False


MISSION_START = "mission started"  # quadlink fly's progress lines (stderr, without --quiet)
MISSION_END = ("quadlink fly: landing", "mission ended early", "interrupted")


@dataclass
class _Sample:
    wall: float
    cpu_s: float  # quadlink's CPU time so far
    core_s: float  # quadlink's core busy time so far (anything)


def fly(
    case: Case,
    out: Path,
    duration_s: float,
    pins: tuple[int, int] | None,
    profile: Path | None = None,
    extra: Sequence[str] = ("--no-view",),
    on_stderr: Callable[[str], None] | None = None,
) -> Run:
    """One flight: quadlink fly pinned to pins[0], its simulator (and any other child) to
    pins[1]; the mission phase (from quadlink's 'mission started' to its landing) is sampled
    for the CPU columns. extra: more options for quadlink fly; on_stderr: given its stderr
    as it comes (bench_view attaches browsers by it)."""
    run = Run(case.label, case.vehicles, case.personality, case.sweep, duration_s=duration_s)
    cmd = [sys.executable]
    cmd += ["-c", PROFILE_WRAPPER, str(profile)] if profile is not None else ["-m", "quadlink"]
    cmd += ["fly", "--config", str(case.config), "--out", str(out), "--duration", f"{duration_s:g}"]
    cmd += ["--no-report", *extra]  # the flight is measured, not the drawing after it

    def pin_to_fly_core() -> None:
        if pins is not None:
            os.sched_setaffinity(0, {pins[0]})

    core = pins[0] if pins is not None else None
    cpu_s = 0.0
    start: _Sample | None = None
    end: _Sample | None = None
    t0 = time.perf_counter()
    err_path = out.parent / f"{out.name}.stderr"
    with open(err_path, "wb") as err, open(err_path, "rb") as progress:
        proc = subprocess.Popen(
            cmd,
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=err,
            preexec_fn=pin_to_fly_core,  # this script runs no threads
        )
        pinned: set[int] = set()
        deadline = time.monotonic() + duration_s + RUN_TIMEOUT_EXTRA_S
        next_scan = 0.0
        seen = b""
        while proc.poll() is None:
            if pins is not None and time.monotonic() >= next_scan:
                _pin_tree(proc.pid, pins[1], pinned)
                next_scan = time.monotonic() + (1.0 if pinned else 0.0)  # the simulator found: rarely
            run.preempted = _involuntary_switches(proc.pid, run.preempted)
            cpu_s = _cpu_s(proc.pid, cpu_s)
            chunk = progress.read()
            if on_stderr is not None and chunk:
                on_stderr(chunk.decode(errors="replace"))
            seen = (seen + chunk)[-4096:]
            text = seen.decode(errors="replace")
            if start is None and MISSION_START in text:
                start = _Sample(time.perf_counter(), cpu_s, _core_busy_s(core))
                seen = b""
            elif start is not None and end is None and any(m in text for m in MISSION_END):
                end = _Sample(time.perf_counter(), cpu_s, _core_busy_s(core))
            if time.monotonic() > deadline:
                proc.terminate()
                try:
                    proc.wait(20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
                run.error = f"no end within {duration_s + RUN_TIMEOUT_EXTRA_S:g} s: stopped"
                break
            time.sleep(0.05)
    run.wall_s = time.perf_counter() - t0
    stderr = err_path.read_text(encoding="utf-8", errors="replace")
    _read_sim_log(run, out / "sitl-mock.log")
    metrics = out / "metrics.json"
    if not metrics.exists():
        errors = [ln for ln in stderr.splitlines() if "error" in ln.lower()]
        last = errors[-1] if errors else (stderr.strip().splitlines() or ["no output"])[-1]
        run.error = run.error or f"exit {proc.returncode}: {last.strip()}"
        return run
    doc = json.loads(metrics.read_text(encoding="utf-8"))
    lat = doc.get("tick_latency_ms") or {}
    run.ticks = int(lat.get("ticks") or 0)
    run.median_ms, run.p99_ms, run.max_ms = lat.get("median"), lat.get("p99"), lat.get("max")
    run.lost = list(doc.get("vehicles_lost") or [])
    run.events = len(doc.get("events") or [])
    run.completed = bool(doc.get("completed"))
    delays = [d for d in (doc.get("loop_delay_ms") or {}).values() if d is not None]
    run.timesync_ms = (float(sorted(delays)[len(delays) // 2]), max(delays)) if delays else None
    if start is not None and end is not None and end.wall > start.wall:
        span = end.wall - start.wall
        used = end.cpu_s - start.cpu_s
        run.cpu_pct = 100.0 * used / span
        run.cpu_per_tick_us = 1e6 * used / run.ticks if run.ticks else None
        if core is not None:
            run.others_pct = max(0.0, 100.0 * (end.core_s - start.core_s - used) / span)
    if not run.completed and not run.error:
        first = (doc.get("events") or [{}])[0]
        run.error = f"mission not completed: {first.get('vehicle', '')}: {first.get('what', 'no event')}"
    return run


def _core_busy_s(core: int | None) -> float:
    """Seconds the core has been busy (anything but idle and iowait) since boot."""
    if core is None:
        return 0.0
    for line in Path("/proc/stat").read_text().splitlines():
        if line.startswith(f"cpu{core} "):
            v = [int(x) for x in line.split()[1:]]
            return (sum(v[:8]) - v[3] - v[4]) / CLOCK_TICKS
    return 0.0


def _cpu_s(pid: int, last: float) -> float:
    """The CPU time [s] the process has used so far (the last reading if it is gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return last
    fields = stat.rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def _involuntary_switches(pid: int, last: int | None) -> int | None:
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return last
    m = re.search(r"^nonvoluntary_ctxt_switches:\s*(\d+)", text, re.MULTILINE)
    return int(m.group(1)) if m else last


def _read_sim_log(run: Run, path: Path) -> None:
    if not path.exists():
        return
    in_mission = False
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        if "the whole fleet is offboard" in line:
            in_mission = True
        if "falling behind" in line:
            run.behind_total += 1
            run.behind_mission += int(in_mission)


# ---------------------------------------------------------------------------- report
def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def _row(r: Run) -> list[str]:
    rate = r.rate_hz
    behind = "-"
    if r.behind_total or r.behind_mission:
        behind = f"yes ({r.behind_mission} in mission, {r.behind_total} in all)"
    elif r.ticks:
        behind = "no"
    return [
        r.label,
        r.personality,
        str(r.vehicles),
        str(r.ticks),
        "-" if rate is None else f"{rate:.1f}",
        _ms(r.median_ms),
        _ms(r.p99_ms),
        _ms(r.max_ms),
        "-" if r.timesync_ms is None else f"{r.timesync_ms[0]:.0f} / {r.timesync_ms[1]:.0f}",
        str(len(r.lost)),
        behind,
        "-" if r.preempted is None else str(r.preempted),
        "-" if r.cpu_pct is None else f"{r.cpu_pct:.0f}",
        "-" if r.cpu_per_tick_us is None else f"{r.cpu_per_tick_us:.0f}",
        "-" if r.others_pct is None else f"{r.others_pct:.0f}",
        f"{r.wall_s:.0f}",
    ]


HEADER = [
    "case",
    "autopilot",
    "vehicles",
    "ticks",
    "tick rate [Hz/vehicle]",
    "median [ms]",
    "p99 [ms]",
    "max [ms]",
    "TIMESYNC med/max [ms]",
    "lost",
    "sim falling behind",
    "preempted",
    "quadlink CPU [%]",
    "CPU per tick [us]",
    "others on core [%]",
    "wall [s]",
]


def print_table(rows: list[list[str]], extra: list[str]) -> None:
    print_rows([HEADER + extra, *rows])


def print_profile(path: Path, top: int) -> None:
    print(
        "\ncProfile of that flight (CPU time; the whole process, preflight and landing too; "
        "the profiler's own overhead inflates many small calls; 'ticks' are control ticks):"
    )
    rows = profile_summary(path)
    print_rows(rows)
    by_name = {row[0]: row for row in rows[1:]}
    mission, ticks = by_name.get("mission.py:_mission"), by_name.get("setpoints.py:control_tick")
    if mission and ticks and int(ticks[1]):
        per = 1e6 * float(mission[3]) / int(ticks[1])
        print(f"mission loop CPU per control tick (one vehicle, one tick): {per:.0f} us under the profiler")
    print(f"\ntop {top} by own time:")
    pstats.Stats(str(path)).sort_stats("tottime").print_stats(top)


def print_rows(rows: list[list[str]]) -> None:
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for k, row in enumerate(rows):
        print("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip())
        if k == 0:
            print("  ".join("-" * w for w in widths))


# ---------------------------------------------------------------------------- main
def _write_fleet(
    tmp: Path, n: int, args: argparse.Namespace, personality: str, *, lockstep: bool = False
) -> Path:
    path = tmp / f"fleet{n}-{personality}{'-lockstep' if lockstep else ''}.yaml"
    cfg = fleet_config(n, args.duration, args.plant_hz, args.spacing, personality)
    cfg["sim"]["lockstep"] = lockstep
    path.write_text(yaml.safe_dump(cfg, sort_keys=False), encoding="utf-8")
    return path


def _best(runs: list[Run]) -> Run:
    """The run with the lowest p99 of those that completed (else the last one)."""
    ok = [r for r in runs if not r.error and r.p99_ms is not None]
    return min(ok, key=lambda r: r.p99_ms or math.inf) if ok else runs[-1]


def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="7,25,50,75,100", help="fleet sizes, leader included, e.g. 7,50")
    ap.add_argument("--duration", type=float, default=12.0, help="mission length of each flight [s]")
    ap.add_argument(
        "--repeat", type=int, default=1, help="flights per case; the one with the lowest p99 is shown"
    )
    ap.add_argument(
        "--personality",
        choices=("px4", "ardupilot"),
        default="px4",
        help="the sweep's autopilot personality (px4: UDP links, ardupilot: TCP links)",
    )
    ap.add_argument(
        "--plant-hz",
        type=float,
        default=2000.0,
        help="simulator physics and companion attitude rate (1000 lets a large fleet keep real time)",
    )
    ap.add_argument("--spacing", type=float, default=3.0, help="grid spacing of the followers [m]")
    ap.add_argument("--no-reference", action="store_true", help="skip the two 7-vehicle reference rows")
    ap.add_argument(
        "--no-bisect",
        action="store_true",
        help="do not bisect between the largest size held and the next one (a few more flights)",
    )
    ap.add_argument(
        "--profile",
        type=int,
        metavar="N",
        help="also fly N vehicles once in lockstep under cProfile (CPU time) and print the costs",
    )
    ap.add_argument(
        "--profile-top", type=int, default=20, help="functions listed by own time from the profile"
    )
    ap.add_argument("--profile-out", metavar="FILE", help="keep the profile (pstats file) there")
    args = ap.parse_args()
    try:
        args.size_list = [int(x) for x in args.sizes.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--sizes: expected comma-separated fleet sizes, got {args.sizes!r}")
    if not args.size_list or any(n < 1 for n in args.size_list):
        ap.error(f"--sizes: expected fleet sizes >= 1, got {args.sizes!r}")
    if args.repeat < 1:
        ap.error(f"--repeat: expected at least 1, got {args.repeat}")
    if not (math.isfinite(args.duration) and args.duration > 0):
        ap.error(f"--duration: expected a number of seconds > 0, got {args.duration:g}")
    return args


def main() -> None:
    args = parse_args()
    sizes: list[int] = args.size_list
    pins = cores()
    if pins is None:
        print(
            f"warning: only {len(os.sched_getaffinity(0))} core available: quadlink and the simulator "
            "share it (the figures are not the one-core-each figures the target asks for)"
        )
    else:
        os.sched_setaffinity(0, {pins[1]})  # this script waits beside the simulator, not on quadlink's core
        print(f"quadlink fly on core {pins[0]}, sitl_mock on core {pins[1]} ({os.cpu_count()} cores)")
    print(
        f"{args.duration:g} s missions at {OUTER_HZ:g} Hz, physics {args.plant_hz:g} Hz, "
        f"followers {args.spacing:g} m apart, sweep with the {args.personality} personality"
        f"{f', best of {args.repeat} flights by p99' if args.repeat > 1 else ''}\n",
        flush=True,
    )

    shown: list[Run] = []
    all_p99: list[list[str]] = []
    with tempfile.TemporaryDirectory(prefix="bench_fly_") as tmp_name:
        tmp = Path(tmp_name)
        cases: list[Case] = []
        if not args.no_reference:
            cases.append(Case("configs/formation.yaml, lockstep", 7, "px4", SHIPPED))
            other = "ardupilot" if args.personality == "px4" else "px4"
            cases.append(Case("real time", 7, other, _write_fleet(tmp, 7, args, other)))
        for n in sizes:
            path = _write_fleet(tmp, n, args, args.personality)
            cases.append(Case("real time", n, args.personality, path, sweep=True))
        counter = iter(range(1, 1 << 30))

        def fly_case(case: Case) -> Run:
            runs = []
            for _ in range(args.repeat):
                print(f"  flying {case.vehicles} vehicles ({case.personality}, {case.label}) ...", end=" ")
                sys.stdout.flush()
                run = fly(case, tmp / f"run{next(counter)}-{case.vehicles}", args.duration, pins)
                runs.append(run)
                print(
                    f"FAILED: {run.error}" if run.error else f"p99 {_ms(run.p99_ms)} ms, {run.wall_s:.0f} s"
                )
            shown.append(_best(runs))
            all_p99.append([_ms(r.p99_ms) for r in runs])
            return shown[-1]

        for case in cases:
            fly_case(case)
        if not args.no_bisect:
            # Between the largest size held and the next size that was not: halve the gap.
            sweep = sorted((r for r in shown if r.sweep), key=lambda r: r.vehicles)
            held_sizes = [r.vehicles for r in sweep if r.holds]
            lo = max(held_sizes, default=0)
            hi = min((r.vehicles for r in sweep if not r.holds and r.vehicles > lo), default=None)
            while lo and hi is not None and hi - lo > max(2, lo // 10):
                mid = (lo + hi) // 2
                path = _write_fleet(tmp, mid, args, args.personality)
                run = fly_case(Case("real time, bisection", mid, args.personality, path, sweep=True))
                lo, hi = (mid, hi) if run.holds else (lo, mid)
        prof = Path(args.profile_out) if args.profile_out else tmp / "fly.prof"
        if args.profile:
            n = args.profile
            # In lockstep: the simulator waits for the profiled (slower) loop, so the flight is
            # the same work per tick as in real time, without vehicles lost to the slowdown.
            path = _write_fleet(tmp, n, args, args.personality, lockstep=True)
            case = Case("lockstep, under cProfile", n, args.personality, path)
            print(f"  flying {n} vehicles ({case.personality}, {case.label}) ...", end=" ", flush=True)
            run = fly(case, tmp / f"profile-{n}", args.duration, pins, prof)
            print(f"FAILED: {run.error}" if run.error else f"p99 {_ms(run.p99_ms)} ms, {run.wall_s:.0f} s")
            shown.append(run)
            all_p99.append([_ms(run.p99_ms)])
        print()
        rows = [_row(r) for r in shown]
        if args.repeat > 1:
            for row, p99s in zip(rows, all_p99, strict=True):
                row.append(", ".join(p99s))
        print_table(rows, extra=["p99 of each flight [ms]"] if args.repeat > 1 else [])
        for r in shown:
            if r.error:
                print(f"  {r.vehicles} vehicles ({r.personality}, {r.label}): {r.error}")
            elif r.events:
                print(
                    f"  {r.vehicles} vehicles ({r.personality}, {r.label}): {r.events} event(s) in the flight"
                )
        busy = [r for r in shown if r.others_pct is not None and r.others_pct > 5.0]
        if busy:
            print(
                f"  note: other processes took more than 5 % of quadlink's core in {len(busy)} flight(s): "
                "the machine was shared, latencies are worse than on a quiet one"
            )
        if args.profile and prof.exists():
            print_profile(prof, args.profile_top)
            if args.profile_out:
                print(f"profile kept in {prof}")

    held = [r for r in shown if r.sweep and r.holds]
    best = max(held, key=lambda r: r.vehicles) if held else None
    print()
    if best is None:
        print(f"largest fleet held (p99 < {P99_LIMIT_MS:g} ms, 50 Hz, no vehicle lost): none of {sizes}")
    else:
        note = " (the simulator fell behind real time during it)" if best.behind_mission else ""
        print(
            f"largest fleet held (p99 < {P99_LIMIT_MS:g} ms, 50 Hz, no vehicle lost): "
            f"{best.vehicles} vehicles (p99 {_ms(best.p99_ms)} ms){note}"
        )
    met = best is not None and best.vehicles >= TARGET_VEHICLES
    tested = any(r.sweep and r.vehicles >= TARGET_VEHICLES for r in shown)
    verdict = "MET" if met else ("NOT MET" if tested else "NOT TESTED (no size >= target flown)")
    cores_note = "" if pins is not None else " (fewer than 2 cores: not the target's setup)"
    print(
        f"target: >= {TARGET_VEHICLES} vehicles at {OUTER_HZ:g} Hz with p99 < {P99_LIMIT_MS:g} ms: "
        f"{verdict}{cores_note}"
    )


if __name__ == "__main__":
    main()
