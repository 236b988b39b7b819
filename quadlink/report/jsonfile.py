"""The one JSON writer (metrics.json, and the other documents the commands write)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np


def write_json(path: Path, doc: dict[str, Any]) -> None:
    """doc as indented JSON, replaced whole (a reader never sees half a file); NaN and
    infinities as null, since JSON has no such numbers (strict readers refuse them)."""
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(_finite(doc), indent=2, default=_plain) + "\n", encoding="utf-8")
    tmp.replace(path)


def _finite(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    if isinstance(x, float | np.floating) and not math.isfinite(float(x)):
        return None
    return x


def _plain(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return _finite(x.tolist())
    raise TypeError(f"not JSON: {type(x).__name__}")
