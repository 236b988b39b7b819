"""``quadlink sweep``'s options, and what it does with them."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from quadlink.errors import QuadlinkError

from .exits import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK


def sweep_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        required=True,
        help="a scenario YAML (configs/paper.yaml) or a study file with a sweep: key",
    )
    p.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="KEY=LO:HI[:N]",
        help="a key and its range (repeat for more keys); N: grid points along it",
    )
    how = p.add_mutually_exclusive_group()
    how.add_argument("--samples", type=int, metavar="N", help="Monte Carlo: this many samples (default 100)")
    how.add_argument(
        "--grid", action="store_true", help="every combination of the keys' N points (default 5 each)"
    )
    p.add_argument(
        "--sampling",
        choices=("lhs", "uniform"),
        help="Monte Carlo sampling: Latin hypercube (default) or uniform",
    )
    p.add_argument("--seed", type=int, help="the Monte Carlo draw's seed (default 0)")
    p.add_argument(
        "--followers", choices=("point-mass", "quadrotor"), help="follower model, over the config's"
    )
    p.add_argument("--duration", type=float, metavar="S", help="each sample's flight [s], over the config's")
    p.add_argument(
        "--tolerance",
        action="append",
        default=[],
        metavar="steady=M|peak=M",
        help="within tolerance: steady errors <= steady (default 0.01 m), disturbance peaks <= peak (0.25 m)",
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--workers", type=int, metavar="K", help="local worker processes (default: every core)"
    )
    where.add_argument(
        "--cluster",
        metavar="ADDRESS",
        help="a Dask scheduler, e.g. tcp://10.0.0.5:8786 (needs quadlink[cluster])",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="finish an interrupted sweep in --out: finished samples are not flown again",
    )
    p.add_argument(
        "--out", required=True, metavar="DIR", help="output folder: rows.csv, summary, figures, index.html"
    )
    p.add_argument(
        "--check-fly",
        type=int,
        default=0,
        metavar="N",
        help="fly N of the samples again with quadlink fly over sitl_mock (a flight config) and compare",
    )
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--no-figures", action="store_true", help="rows and summary only")


def _spec(args: argparse.Namespace) -> Any:
    from quadlink.sweep.spec import SweepSpec, Tolerance, check_spec, parse_range, read_sweep_file

    study = read_sweep_file(args.config)
    fields: dict[str, Any] = study if study is not None else {"config": args.config, "ranges": ()}
    ranges = list(fields["ranges"])
    for text in args.vary:
        r = parse_range(text)
        ranges = [x for x in ranges if x.key != r.key] + [r]  # the command line's, over the file's
    fields["ranges"] = tuple(ranges)
    for name, value in (
        ("samples", args.samples),
        ("sampling", args.sampling),
        ("seed", args.seed),
        ("followers", args.followers),
        ("duration_s", args.duration),
    ):
        if value is not None:
            fields[name] = value
    if args.grid:
        fields["grid"] = True
    elif args.samples is not None:
        fields["grid"] = False
    tol = fields.get("tolerance", Tolerance())
    for text in args.tolerance:
        name, _, value = text.partition("=")
        try:
            number = float(value)
        except ValueError:
            raise QuadlinkError(f"--tolerance {text!r}: expected steady=METRES or peak=METRES") from None
        if name not in ("steady", "peak"):
            raise QuadlinkError(f"--tolerance {text!r}: expected steady=METRES or peak=METRES")
        tol = replace(tol, **{f"{name}_m": number})
    fields["tolerance"] = tol
    return check_spec(SweepSpec(**fields))


def run_sweep_command(args: argparse.Namespace) -> int:
    from quadlink.sweep import backends
    from quadlink.sweep.run import run_sweep
    from quadlink.sweep.study import write_study

    spec = _spec(args)
    out = Path(args.out)
    if args.check_fly:
        _check_fly_possible(spec, args.check_fly)
    if args.cluster:
        from quadlink.sweep.cluster import dask_backend

        submit, workers, close = dask_backend(args.cluster)
    else:
        workers = args.workers if args.workers is not None else backends.cores()
        if workers < 1:
            raise QuadlinkError(f"--workers: expected at least 1, got {workers}")
        submit, close = backends.local(workers), (lambda: None)
    try:
        result = run_sweep(spec, out, submit, workers=workers, resume=args.resume, quiet=args.quiet)
    finally:
        close()
    paths = write_study(spec, out, figures=not args.no_figures)
    for path in paths:
        print(f"  wrote {path}", file=sys.stderr)
    if result.interrupted:
        print(
            f"INTERRUPTED: {result.done} samples have rows; finish with the same command and --resume",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    if args.check_fly and not _check_fly(spec, out, args.check_fly, args.quiet):
        return EXIT_FAILED
    if result.failed:
        print(
            f"FAILED: {result.failed} samples could not be flown (reasons in {out / 'failures.csv'}); "
            "--resume flies them again",
            file=sys.stderr,
        )
        return EXIT_FAILED
    print(f"results in {out}/")
    return EXIT_OK


def _check_fly_possible(spec: Any, n: int) -> None:
    """--check-fly compares like with like, or refuses before the sweep flies."""
    from quadlink.sweep.keys import RESPONSE_KEYS

    if n < 0:
        raise QuadlinkError(f"--check-fly: expected a number of samples >= 0, got {n}")
    given = [r.key for r in spec.ranges if r.key in RESPONSE_KEYS]
    if given:
        raise QuadlinkError(
            f"--check-fly: {given[0]} models an autopilot's loop that quadlink fly over sitl_mock does not "
            "fly (its own PX4 or ArduPilot loops do): there is nothing alike to compare"
        )
    if spec.followers == "point-mass":
        raise QuadlinkError("--check-fly: quadlink fly flies quadrotor followers, not point masses")


def _check_fly(spec: Any, out: Path, n: int, quiet: bool) -> bool:
    """--check-fly: n flown samples against the engine's; prints the table, True if they agree."""
    import json

    from quadlink.config.yamlfile import read_yaml
    from quadlink.sweep.checkfly import AGREE, check_fly, pick
    from quadlink.sweep.rows import read_rows
    from quadlink.sweep.task import base_scenario

    keys = [r.key for r in spec.ranges]
    _, rows = read_rows(out / "rows.csv")
    # within tolerance first: where the formation holds is where the engine must be right (at
    # the edge of the stable region both runs split between modes, README "quadlink sweep")
    ok = [(int(r["sample"]), {k: float(r[k]) for k in keys}) for r in rows if r["outcome"] == "ok"]
    flown = [(int(r["sample"]), {k: float(r[k]) for k in keys}) for r in rows if r["outcome"] != "diverged"]
    chosen = pick(ok if len(ok) >= n else flown, n)
    docs: dict[int, Any] = {}
    with (out / "metrics.jsonl").open(encoding="utf-8") as f:
        for line in f:
            try:
                doc = json.loads(line)
            except ValueError:
                continue  # a line a kill cut short (a resume drops it)
            if doc.get("sample") in chosen:
                docs[doc["sample"]] = doc
    chosen = [i for i in chosen if i in docs]
    data = read_yaml(spec.config, "config")
    base = base_scenario(spec.config, data, spec.followers, spec.duration_s)
    results = check_fly(out, data, base, {i: dict(flown)[i] for i in chosen}, docs, spec.duration_s, quiet)
    print(f"check-fly: the engine against quadlink fly over sitl_mock (agree: within {100 * AGREE:g} %)")
    for r in results:
        e, f_ = r["engine"], r["fly"]
        inputs = ", ".join(f"{k}={r[k]:.4g}" for k in keys)
        print(
            f"  sample {r['sample']} ({inputs}): leader steady {1e3 * e['leader_steady_m']:.4g} / "
            f"{1e3 * f_['leader_steady_m']:.4g} mm, follower peak {1e3 * e['follower_peak_m']:.4g} / "
            f"{1e3 * f_['follower_peak_m']:.4g} mm: {'agree' if r['agree'] else 'DISAGREE'}"
        )
    return all(r["agree"] for r in results)
