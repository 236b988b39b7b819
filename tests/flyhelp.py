"""Flying the shipped formation config, edited, for the ``quadlink fly`` tests."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml

from quadlink import cli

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


def fly(config: Path, out: Path, duration: float | None = None) -> tuple[int, dict[str, Any]]:
    """Run ``quadlink fly`` in this process; (exit code, metrics.json or {})."""
    argv = ["fly", "--config", str(config), "--out", str(out), "--quiet"]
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
