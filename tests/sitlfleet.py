"""A free-running ``sitl-mock`` process standing in for real SITL instances, and the shipped
SITL configs pointed at it, for the tests that fly them as a user would."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml

from sitl_mock.harness import free_base_port

ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def sitl_fleet(
    personality: str, n: int = 7, *args: str, scenario: Path | None = None
) -> Iterator[tuple[int, subprocess.Popen[str]]]:
    """``python -m sitl_mock`` on a free block of ports; yields (base port, process) once it
    says ready, and stops it (SIGTERM, then SIGKILL) afterwards."""
    base = free_base_port(n, personality)
    cmd = [sys.executable, "-m", "sitl_mock", "--personality", personality, "--base-port", str(base)]
    cmd += ["--scenario", str(scenario or ROOT / "configs" / "sitl-mock-hexagon.yaml"), *args]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        lines = []
        deadline = time.monotonic() + 600  # a hang guard: a cold compile is minutes on a slow machine
        while time.monotonic() < deadline:
            line = proc.stdout.readline() if proc.stdout else ""
            if not line:
                raise AssertionError(f"sitl-mock exited: {''.join(lines)[-2000:]}")
            lines.append(line)
            if "sitl-mock: ready" in line:
                break
        yield base, proc
    finally:
        stop(proc, signal.SIGTERM, 20.0)


def stop(proc: subprocess.Popen[Any], sig: int, grace_s: float) -> None:
    """Ask a child to end (it lands and closes its logs), then kill it after grace_s."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def pointed_at(config: Path, base: int, out: Path, **edits: Any) -> Path:
    """A copy of a shipped SITL config whose vehicles' URLs are the fleet's, with top-level
    sections edited ({"limits": {...}} merged, other values replaced)."""
    cfg = yaml.safe_load(config.read_text(encoding="utf-8"))
    for i, v in enumerate(cfg["vehicles"]):
        if v["url"].startswith("tcp:"):
            v["url"] = f"tcp:127.0.0.1:{base + 10 * i}"
        else:
            v["url"] = f"udpin:127.0.0.1:{base + i}"
    for key, value in edits.items():
        if isinstance(value, dict) and isinstance(cfg.get(key), dict):
            cfg[key] = {**cfg[key], **value}
        else:
            cfg[key] = value
    path = out / config.name
    path.write_text(yaml.safe_dump(cfg, sort_keys=False), encoding="utf-8")
    return path


def fly_subprocess(
    config: Path, out: Path, duration: float, timeout_s: float = 1800
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "quadlink",
            "fly",
            "--config",
            str(config),
            "--out",
            str(out),
            "--duration",
            f"{duration:g}",
        ],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        cwd=out.parent,
    )


def base_port_of(text: str) -> int:
    m = re.search(r"base port (\d+)", text)
    assert m is not None, text[-500:]
    return int(m.group(1))
