"""``sim: embedded``: a sitl_mock fleet for a config's vehicles, run as its own process.

The fleet is a separate process on purpose: it is what a real fleet is to quadlink (sockets,
its own clock, its own frame code), and it leaves the flight loop a core of its own. The
scenario handed to it is written beside the flight log, so a run can be reproduced with
``sitl-mock --scenario`` alone.
"""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from quadlink.config.scenario import Scenario
from quadlink.errors import QuadlinkError

READY_TIMEOUT_S = 180.0  # the first run on a machine compiles the plant's kernels


@dataclass
class EmbeddedFleet:
    process: subprocess.Popen[bytes]
    urls: dict[str, str]  # vehicle name -> URL to reach it
    log_path: Path
    scenario_path: Path

    def stop(self, timeout_s: float = 10.0) -> int | None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5.0)
        return self.process.returncode


def fleet_order(s: Scenario) -> list[str]:
    """Vehicle names in the simulator's order: the leader first (its loads are vehicle 0's)."""
    return [v.name for v in s.leaders] + [v.name for v in s.followers]


def sim_scenario(s: Scenario) -> dict[str, Any]:
    """The sitl_mock scenario (``sitl_mock.scenario``) of a quadlink config."""
    sim = s.flight.sim
    assert sim is not None
    by_name = {v.name: v for v in s.vehicles}
    # The vehicles boot facing the reference's yaw when the config gives one, else north as
    # SITL does (fly then holds the leader's heading); sim.heading_deg overrides both.
    yaw_enu = float(s.reference(np.array([0.0])).yaw[0]) if s.reference_yaw_given else math.pi / 2
    heading_deg = (90.0 - math.degrees(yaw_enu)) % 360.0
    if sim.heading_deg is not None:
        heading_deg = sim.heading_deg % 360.0
    d = s.disturbances
    a = s.airframe

    def axes(mask: tuple[float, float, float]) -> str:
        return "".join(c for c, m in zip("xyz", mask, strict=True) if m) or "x"

    def amp(enabled: bool, value: float) -> float:
        return value if enabled else 0.0

    return {
        "vehicles": [
            {"spawn_enu_m": list(by_name[n].spawn_enu_m), "yaw_deg": heading_deg} for n in fleet_order(s)
        ],
        "physics_hz": s.rates.plant_hz,
        "attitude": s.attitude.loop,
        "ready_after_s": sim.ready_after_s,
        "companion": sim.companion,
        "td_r": s.gains.td_r,
        "seed": sim.seed,
        "noise": {"position_m": sim.noise_position_m, "attitude_rad": sim.noise_attitude_rad},
        "faults": sim.faults,
        "disturbances": {
            "step_n": amp(d.step_enabled, d.step_amplitude_n),
            "step_time_s": d.step_time_s,
            "step_axes": axes(d.step_axes),
            "torque_nm": amp(d.torque_enabled, d.torque_amplitude_nm),
            "torque_phase_s": d.torque_phase_s,
            "torque_axes": axes(d.torque_axes),
            "pulse_m_s2": amp(d.pulse_enabled, d.pulse_amplitude_m_s2),
            "pulse_centers_s": list(d.pulse_centers_s),
            "pulse_width_s": d.pulse_width_s,
            "pulse_axes": axes(d.pulse_axes),
            "wind_enu_m_s": list(d.wind_enu_m_s),
            "start": "offboard",
        },
        "airframe": {
            "mass_kg": a.mass_kg * d.mass_scale,
            "calibrated_mass_kg": a.mass_kg,  # an unknown payload: the motors are as calibrated
            "inertia_kg_m2": [x * d.inertia_scale for x in a.inertia_kg_m2],
            "drag_linear_n_s_m": list(a.drag_linear_n_s_m),
            "drag_angular_n_m_s": list(a.drag_angular_n_m_s),
            "arm_m": a.arm_m,
            "torque_coeff": a.torque_coeff,
            "thrust_coeff": a.thrust_coeff,
            "rotor_speed_max_rad_s": a.rotor_speed_max_rad_s,
            "rotors_reversible": a.rotors_reversible,
            "airmode": a.airmode,
        },
    }


def start(s: Scenario, out: Path, progress: Any = None, signing_key_file: str | None = None) -> EmbeddedFleet:
    """Start the fleet and wait until its ports are open. signing_key_file: the fleet signs
    with the key in it (its path goes on the command line, never the key)."""
    sim = s.flight.sim
    assert sim is not None
    scenario_path = out / "sitl_mock_scenario.yaml"
    scenario_path.write_text(yaml.safe_dump(sim_scenario(s), sort_keys=False), encoding="utf-8")
    log_path = out / "sitl-mock.log"
    cmd = [
        sys.executable,
        "-m",
        "sitl_mock",
        "--scenario",
        str(scenario_path),
        "--personality",
        sim.personality,
        "--base-port",
        "auto",
        "--speedup",
        f"{sim.speedup:g}",
        "--lockstep-hz",
        f"{s.rates.outer_hz:g}",
        "--lockstep-timeout",
        f"{sim.lockstep_timeout_s:g}",
        "--parent",
        str(os.getpid()),
    ]
    if sim.lockstep:
        cmd.append("--lockstep")
    if signing_key_file is not None:
        cmd += ["--signing-key-file", str(Path(signing_key_file).resolve())]
    if sim.onboard_log:
        cmd += ["--onboard-log", str(out / "onboard")]  # the vehicles' own logs, as autopilots keep them
    log = open(log_path, "wb", buffering=0)  # noqa: SIM115 - the child writes it; closed below
    try:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    finally:
        log.close()
    fleet = EmbeddedFleet(proc, {}, log_path, scenario_path)
    base = _wait_ready(fleet, progress)
    names = fleet_order(s)
    for i, name in enumerate(names):
        if sim.personality == "ardupilot":
            fleet.urls[name] = f"tcp:127.0.0.1:{base + 10 * i}"
        else:
            fleet.urls[name] = f"udpin:127.0.0.1:{base + i}"
    return fleet


def _wait_ready(fleet: EmbeddedFleet, progress: Any) -> int:
    deadline = time.monotonic() + READY_TIMEOUT_S
    told = False
    while time.monotonic() < deadline:
        text = fleet.log_path.read_text(encoding="utf-8", errors="replace")
        m = re.search(r"sitl-mock: base port (\d+)", text)
        if m and "sitl-mock: ready" in text:
            return int(m.group(1))
        if fleet.process.poll() is not None:
            last = text.strip().splitlines()[-1] if text.strip() else "no output"
            raise QuadlinkError(f"sim: embedded: sitl_mock exited with {fleet.process.returncode}: {last}")
        if not told and progress is not None and time.monotonic() > deadline - READY_TIMEOUT_S + 2.0:
            progress("  starting the embedded fleet (the first run on a machine compiles its kernels)")
            told = True
        time.sleep(0.05)
    fleet.stop()
    raise QuadlinkError(
        f"sim: embedded: sitl_mock did not start within {READY_TIMEOUT_S:g} s (see {fleet.log_path})"
    )
