"""``quadlink sweep``: hand the samples out in batches, write each row as it comes back, resume.

The output folder holds ``sweep.json`` (the definition: a resume must be of the same sweep),
``rows.csv`` (a row per finished sample), ``metrics.jsonl`` (each sample's whole metrics
document), ``failures.csv`` (samples that could not be flown, with the reason; a resume
flies them again), then the summary and figures (``quadlink.sweep.study``).
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from quadlink.config.yamlfile import read_yaml
from quadlink.errors import QuadlinkError, one_line
from quadlink.report.progress import ProgressLine

from .keys import FLEET_KEYS, LINK_KEYS, config_part, scenario_for
from .rows import RowsFile, columns, read_rows
from .spec import SweepSpec
from .task import Batch, base_scenario

MAX_BATCH = 16  # samples a batch: memory (about 15 MB a sample at RECORD_HZ) and progress


@dataclass
class Outcome:
    done: int = 0  # samples with a row, this run and earlier
    failed: int = 0
    interrupted: bool = False


Submit = Callable[[list[Batch]], Iterator[tuple[Batch, Any, BaseException | None]]]


def batches(
    spec: SweepSpec, data: dict[str, Any], pending: list[int], points: list[dict[str, float]], workers: int
) -> list[Batch]:
    """Pending samples grouped by their config keys, cut into batches that keep every worker busy."""
    groups: dict[tuple[tuple[str, float], ...], list[int]] = {}
    for i in pending:
        groups.setdefault(config_part(points[i]), []).append(i)
    out = []
    for part, ids in groups.items():
        # about four batches a worker: progress shows, and a kill loses little
        size = max(1, min(MAX_BATCH, math.ceil(len(ids) / (4 * max(1, workers)))))
        for k in range(0, len(ids), size):
            chosen = tuple((i, points[i]) for i in ids[k : k + size])
            out.append(
                Batch(
                    spec.config,
                    data,
                    spec.followers,
                    spec.duration_s,
                    part,
                    chosen,
                    spec.tolerance,
                    spec.seed,
                )
            )
    return out


def config_keys(spec: SweepSpec) -> set[str]:
    return {r.key for r in spec.ranges if r.key not in FLEET_KEYS and r.key not in LINK_KEYS}


def _definition(spec: SweepSpec, data: dict[str, Any]) -> dict[str, Any]:
    return {"spec": spec.as_dict(), "config_data": data}


def _prepare(spec: SweepSpec, out: Path, resume: bool, data: dict[str, Any]) -> set[int]:
    """The output folder made ready; returns the samples already done (a resume)."""
    definition = json.loads(json.dumps(_definition(spec, data)))
    path = out / "sweep.json"
    if path.exists() and not resume:
        raise QuadlinkError(
            f"--out {out}: a sweep is already there: add --resume to finish it, or choose another folder"
        )
    if resume and not path.exists():
        raise QuadlinkError(f"--resume: {out} holds no sweep (no sweep.json)")
    if resume:
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise QuadlinkError(f"--resume: {path}: unreadable: {exc}") from None
        if old != definition:
            raise QuadlinkError(
                f"--resume: {path}: a different sweep (keys, samples, seed or config changed): "
                "start it in another folder"
            )
        header, rows = read_rows(out / "rows.csv")
        if header and header != columns([r.key for r in spec.ranges]):
            raise QuadlinkError(f"--resume: {out / 'rows.csv'}: its columns are not this sweep's")
        try:
            done = {int(r["sample"]) for r in rows}
        except ValueError:
            raise QuadlinkError(f"--resume: {out / 'rows.csv'}: a sample number that is not one") from None
        _keep_documents(out / "metrics.jsonl", done)
        return done
    leftovers = [n for n in ("rows.csv", "metrics.jsonl") if (out / n).exists()]
    if leftovers:
        raise QuadlinkError(f"--out {out}: holds {leftovers[0]} but no sweep.json: choose an empty folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(definition, indent=1) + "\n", encoding="utf-8")
    except OSError as exc:
        raise QuadlinkError(f"--out {out}: cannot write: {exc.strerror or exc}") from None
    return set()


def _keep_documents(path: Path, done: set[int]) -> None:
    """metrics.jsonl as its rows say: one document per sample with a row (a kill can leave a
    document without its row, or half a line); rewritten whole, then moved into place."""
    if not path.exists():
        return
    kept: dict[int, str] = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            number = int(json.loads(line)["sample"])
        except (ValueError, KeyError, TypeError):
            continue  # the line a kill cut short
        if number in done:
            kept[number] = line
    tmp = path.with_suffix(".jsonl.tmp")
    tmp.write_text("".join(f"{kept[k]}\n" for k in sorted(kept)), encoding="utf-8")
    os.replace(tmp, path)


def _failures(path: Path, resume: bool) -> tuple[TextIO, Any]:
    """failures.csv, appended to on a resume (its reasons stay until the samples fly)."""
    fresh = not (resume and path.exists())
    f = path.open("w" if fresh else "a", encoding="utf-8", newline="")
    writer = csv.writer(f, lineterminator="\n")
    if fresh:
        writer.writerow(["sample", "reason"])
    return f, writer


def _compact_failures(path: Path, done: set[int]) -> None:
    """After a run: only the samples still without a row, each once (the newest reason)."""
    with path.open(encoding="utf-8", newline="") as f:
        reasons = {r["sample"]: r["reason"] for r in csv.DictReader(f) if r.get("sample", "").isdigit()}
    with path.open("w", encoding="utf-8", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(["sample", "reason"])
        for k in sorted(reasons, key=int):
            if int(k) not in done:
                writer.writerow([k, reasons[k]])


def _progress(total: int, quiet: bool, sim_s: float) -> ProgressLine:
    def line(done: float, n: float, wall: float) -> str:
        rate = done * sim_s / max(wall, 1e-9)
        left = (n - done) * wall / done if done else math.nan
        eta = f"{left:5.0f} s left" if math.isfinite(left) else "  ... s left"
        share = 100 * done / max(n, 1)
        return f"  sweep {done:6.0f} / {n:.0f} samples  {share:5.1f} %  {rate:7.1f} scenario-s/s  {eta}"

    return ProgressLine(line, quiet=quiet)


def run_sweep(
    spec: SweepSpec, out: Path, submit: Submit, *, workers: int, resume: bool, quiet: bool
) -> Outcome:
    """Fly every sample not done yet through ``submit`` (a backend: ``quadlink.sweep.backends``)."""
    data = read_yaml(spec.config, "config")
    base = base_scenario(spec.config, data, spec.followers, spec.duration_s)  # the file's errors, first
    points = spec.points()
    # a misspelt config key or a value out of its bounds is the command line's mistake (one
    # line, exit 2), not every sample's: the config keys are read at both ends of their ranges
    for end in ("lo", "hi"):
        part = tuple(sorted((r.key, getattr(r, end)) for r in spec.ranges if r.key in config_keys(spec)))
        scenario_for(data, base, part, {"followers": spec.followers})
    done = _prepare(spec, out, resume, data)
    pending = [i for i in range(len(points)) if i not in done]
    result = Outcome(done=len(done))
    keys = [r.key for r in spec.ranges]
    rows = RowsFile(out / "rows.csv", columns(keys))
    failures, failed_rows = _failures(out / "failures.csv", resume)
    flown = set(done)
    print(
        f"quadlink sweep: {len(points)} samples of {base.name} ({'grid' if spec.grid else spec.sampling}), "
        f"{len(done)} already done; {len(pending)} to fly on {workers} worker{'s' if workers != 1 else ''}",
        file=sys.stderr,
    )
    try:
        with (
            open(out / "metrics.jsonl", "a", encoding="utf-8") as docs,
            _progress(len(points), quiet, base.duration_s) as bar,
        ):
            bar.update(len(done), len(points))
            for batch, got, error in submit(batches(spec, data, pending, points, workers)):
                if error is not None:
                    for i, _ in batch.samples:
                        failed_rows.writerow([i, one_line(error)])
                    failures.flush()
                    result.failed += len(batch.samples)
                    continue
                for row, doc in got:
                    rows.write(row)  # the row first: a document without its row is dropped on resume
                    docs.write(json.dumps({"sample": row["sample"], **doc}) + "\n")
                    docs.flush()
                    flown.add(int(row["sample"]))
                result.done += len(got)
                bar.update(result.done, len(points))
    except KeyboardInterrupt:
        result.interrupted = True
    finally:
        rows.close()
        failures.close()
    if not result.interrupted:
        _compact_failures(out / "failures.csv", flown)
    return result
