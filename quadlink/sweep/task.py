"""The unit of work a sweep hands out: a batch of samples flown side by side in one engine run.

Plain data in, plain data out, so that a local process pool and a cluster's workers run the
same function (``run_batch``) and give the same rows.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from typing import Any

from quadlink.config.scenario import Scenario, scenario_from_dict, with_duration
from quadlink.sim.batch import simulate_batch
from quadlink.sim.report import metrics_document

from .keys import link_of, scenario_for, variation_of
from .rows import outcome, summary_figures
from .spec import Tolerance

RECORD_HZ = 100.0  # metrics of a sample are read at this rate (a pulse of 0.1 s is 10 samples)


@dataclass(frozen=True)
class Batch:
    source: str  # the scenario file (for messages)
    data: dict[str, Any]  # its contents
    followers: str | None
    duration_s: float | None
    part: tuple[tuple[str, float], ...]  # the config keys all its samples share
    samples: tuple[tuple[int, dict[str, float]], ...]  # (sample number, values)
    tolerance: Tolerance
    seed: int = 0  # the sweep's: with the sample number, each sample's link draws


def base_scenario(
    source: str, data: dict[str, Any], followers: str | None, duration_s: float | None
) -> Scenario:
    s = scenario_from_dict(data, source, followers=followers)
    return with_duration(s, duration_s, "duration_s") if duration_s is not None else s


def run_batch(b: Batch) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """(row, metrics document) for each sample of the batch, in the batch's order."""
    base = base_scenario(b.source, b.data, b.followers, b.duration_s)
    s = scenario_for(b.data, base, b.part, {"followers": b.followers})
    if b.duration_s is not None and s is not base:
        s = replace(s, duration_s=base.duration_s)
    variations = [variation_of(v, link_seed=b.seed * 1_000_003 + number) for number, v in b.samples]
    results = simulate_batch(s, variations, record_hz=RECORD_HZ, link=link_of(b.part, s))
    out = []
    for (number, values), r in zip(b.samples, results, strict=True):
        doc = metrics_document(r)
        doc.pop("config", None)
        fig = summary_figures(doc, r)
        row: dict[str, Any] = {"sample": number, **values, "outcome": outcome(r, fig, b.tolerance), **fig}
        row["reason"] = r.diverged_reason or ""
        doc["wall_s"] = r.wall_s / max(1, len(b.samples))
        out.append((row, json.loads(json.dumps(doc, default=_plain))))
    return out


def _plain(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return float(x)
