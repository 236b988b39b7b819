"""Flying the shipped formation config, edited, for the ``quadlink fly`` tests."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import yaml
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from quadlink import cli
from quadlink.mavlink.codec import SIGNALS_NAME

ROOT = Path(__file__).resolve().parents[1]
FORMATION = ROOT / "configs" / "formation.yaml"


def formation_config(tmp: Path, name: str = "flight", **edits: Any) -> Path:
    """configs/formation.yaml with top-level sections merged from edits ({"sim": {...}})."""
    cfg = yaml.safe_load(FORMATION.read_text(encoding="utf-8"))
    for key, value in edits.items():
        if (
            isinstance(value, dict)
            and isinstance(cfg.get(key), dict)
            and key not in ("formation", "reference")
        ):
            cfg[key] = {**cfg[key], **value}
        else:
            cfg[key] = value
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False), encoding="utf-8")
    return path


def fly(
    config: Path, out: Path, duration: float | None = None, report: bool = False
) -> tuple[int, dict[str, Any]]:
    """Run ``quadlink fly`` in this process; (exit code, metrics.json or {}). The report after
    the flight is drawn only when asked (its own tests do): the other tests need the flight."""
    argv = ["fly", "--config", str(config), "--out", str(out), "--quiet"]
    if not report:
        argv.append("--no-report")
    if duration is not None:
        argv += ["--duration", f"{duration:g}"]
    code = cli.main(argv)
    metrics = out / "metrics.json"
    return code, json.loads(metrics.read_text(encoding="utf-8")) if metrics.exists() else {}


def pulse_peaks(doc: dict[str, Any], t_event: float) -> dict[str, tuple[float, float | None]]:
    """Per follower: (peak |e| [m], settle [s]) of the event at t_event."""
    out = {}
    for name, v in doc["vehicles"].items():
        if v["role"] != "follower":
            continue
        e = next((e for e in v.get("events", []) if abs(e["t_s"] - t_event) < 1e-6), None)
        if e is not None:  # a vehicle that stopped flying before the event has none
            out[name] = (e["peak_norm_m"], e["settle_s"])
    return out


def tick_records(msgs: list[Any], index: int) -> list[Any]:
    """The control ticks' signal records (DEBUG_FLOAT_ARRAY ``ql_ctl``) of vehicle index, told
    apart by name: ``ql_world`` records share the array id."""
    return [
        m
        for m in msgs
        if m.get_type() == "DEBUG_FLOAT_ARRAY" and m.name == SIGNALS_NAME and m.array_id == index
    ]


class TlogTail:
    """Follows a flight log as ``quadlink fly`` writes it (record by record: an 8-byte
    timestamp, then one MAVLink packet) and gives the newest mission time its ticks logged.
    Tests time their actions by this, the flight's own clock, not by wall-clock sleeps."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0
        self._buf = b""
        self._parser = mav.MAVLink(None)
        self.mission_s: float | None = None

    def poll(self) -> float | None:
        if not self.path.exists():
            return None
        with self.path.open("rb") as f:
            f.seek(self._offset)
            chunk = f.read()
        self._offset += len(chunk)
        self._buf += chunk
        while len(self._buf) >= 8 + 3:
            magic, length = self._buf[8], self._buf[9]
            if magic == 0xFD:
                size = 12 + length + (13 if self._buf[10] & 1 else 0)
            elif magic == 0xFE:
                size = 8 + length
            else:  # not a record start: the log is not ours, or is damaged
                raise AssertionError(
                    f"{self.path}: no MAVLink packet at offset {self._offset - len(self._buf)}"
                )
            if len(self._buf) < 8 + size:
                break
            packet, self._buf = self._buf[8 : 8 + size], self._buf[8 + size :]
            m = self._parser.decode(bytearray(packet))
            if m.get_type() == "DEBUG_FLOAT_ARRAY" and m.name == SIGNALS_NAME:
                self.mission_s = max(self.mission_s or 0.0, float(m.data[0]))
        return self.mission_s

    def wait_for(self, mission_s: float, give_up_wall_s: float = 600.0) -> float:
        """Blocks until a tick at or after mission_s is logged; returns the newest mission time.
        The wall-clock bound only stops a test that would otherwise hang."""
        deadline = time.monotonic() + give_up_wall_s
        while time.monotonic() < deadline:
            now = self.poll()
            if now is not None and now >= mission_s:
                return now
            time.sleep(0.02)
        raise AssertionError(f"{self.path}: mission time {mission_s} s never logged")


def read_tlog(path: Path) -> list[Any]:
    """Every message of a tlog, read by pymavlink (the field's reader, not ours)."""
    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    while (m := log.recv_match()) is not None:
        out.append(m)
    return out


def child_pid(pid: int) -> int | None:
    """The first child process of pid (``quadlink fly``'s embedded sitl_mock), from /proc."""
    try:
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return None
    return int(kids[0]) if kids else None
