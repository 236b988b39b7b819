"""A sweep's definition: the keys varied and their ranges, the sampling, the tolerances; and
the samples it makes (deterministic from the seed).

``--vary KEY=LO:HI[:N]``: KEY from ``quadlink.sweep.keys``; N is the grid's points along the
key (``--grid``; default 5) and is ignored by Monte Carlo, which draws ``--samples`` points,
uniformly or by Latin hypercube (one point in each of N equal strata of every key).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadlink.config.node import Node
from quadlink.config.yamlfile import read_yaml
from quadlink.errors import QuadlinkError

from .keys import FLEET_KEYS, LINK_KEYS, check_key

SAMPLINGS = ("lhs", "uniform")
GRID_POINTS = 5
MAX_SAMPLES = 1_000_000
MAX_SEED = 1_000_000_000


@dataclass(frozen=True)
class Range:
    key: str
    lo: float
    hi: float
    points: int | None = None  # along the key in a grid


@dataclass(frozen=True)
class Tolerance:
    """A flown sample is within tolerance when every vehicle's steady error and every
    disturbance peak are at most these [m] (and no limit is active at the end of the flight)."""

    steady_m: float = 0.01
    peak_m: float = 0.25


@dataclass(frozen=True)
class SweepSpec:
    config: str  # the scenario file
    ranges: tuple[Range, ...]
    samples: int = 100
    grid: bool = False
    sampling: str = "lhs"
    seed: int = 0
    tolerance: Tolerance = field(default_factory=Tolerance)
    followers: str | None = None  # the scenario's followers_model, overridden
    duration_s: float | None = None

    def points(self) -> list[dict[str, float]]:
        """The samples, index = sample number."""
        if self.grid:
            axes = [
                np.linspace(r.lo, r.hi, r.points or GRID_POINTS) if r.hi != r.lo else np.array([r.lo])
                for r in self.ranges
            ]
            return [
                dict(zip((r.key for r in self.ranges), map(float, p), strict=True))
                for p in itertools.product(*axes)
            ]
        rng = np.random.default_rng(self.seed)
        n, d = self.samples, len(self.ranges)
        if self.sampling == "lhs":
            u = (np.array([rng.permutation(n) for _ in range(d)]).T + rng.uniform(size=(n, d))) / n
        else:
            u = rng.uniform(size=(n, d))
        lo = np.array([r.lo for r in self.ranges])
        hi = np.array([r.hi for r in self.ranges])
        x = lo + u * (hi - lo)
        return [{r.key: float(x[i, j]) for j, r in enumerate(self.ranges)} for i in range(n)]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def parse_range(text: str, source: str = "--vary") -> Range:
    """``KEY=LO:HI[:N]`` (N: grid points along the key)."""
    key, eq, span = text.partition("=")
    key = key.strip()
    parts = span.split(":")
    if not eq or len(parts) not in (2, 3):
        raise QuadlinkError(f"{source} {text!r}: expected KEY=LO:HI or KEY=LO:HI:N")
    check_key(key, f"{source} {text!r}")
    try:
        lo, hi = float(parts[0]), float(parts[1])
        points = int(parts[2]) if len(parts) == 3 else None
    except ValueError:
        raise QuadlinkError(f"{source} {text!r}: expected numbers LO:HI and a whole N") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise QuadlinkError(f"{source} {text!r}: expected finite LO <= HI")
    if points is not None and not 1 <= points <= 1000:
        raise QuadlinkError(f"{source} {text!r}: expected N in 1..1000 grid points")
    fk = FLEET_KEYS.get(key) or LINK_KEYS.get(key)
    if fk is not None and not (fk.minimum <= lo and hi <= fk.maximum):
        raise QuadlinkError(
            f"{source} {text!r}: {key} must stay within [{fk.minimum:g}, {fk.maximum:g}] {fk.unit}"
        )
    return Range(key, lo, hi, points)


def check_spec(spec: SweepSpec) -> SweepSpec:
    keys = [r.key for r in spec.ranges]
    if not keys:
        raise QuadlinkError("quadlink sweep: nothing to vary: give at least one --vary KEY=LO:HI")
    if len(set(keys)) != len(keys):
        raise QuadlinkError(f"quadlink sweep: a key is varied twice: {', '.join(keys)}")
    if spec.sampling not in SAMPLINGS:
        raise QuadlinkError(f"--sampling: expected one of {', '.join(SAMPLINGS)}, got {spec.sampling!r}")
    n = (
        math.prod((r.points or GRID_POINTS) if r.hi != r.lo else 1 for r in spec.ranges)
        if spec.grid
        else spec.samples
    )
    if not 1 <= n <= MAX_SAMPLES:
        raise QuadlinkError(f"quadlink sweep: {n} samples: expected 1..{MAX_SAMPLES}")
    if not 0 <= spec.seed <= MAX_SEED:
        raise QuadlinkError(f"--seed: expected a whole number in 0..{MAX_SEED}, got {spec.seed}")
    for name, v in (("steady", spec.tolerance.steady_m), ("peak", spec.tolerance.peak_m)):
        if not (math.isfinite(v) and v > 0):
            raise QuadlinkError(f"--tolerance {name}: expected a positive number of metres, got {v:g}")
    return spec


def read_sweep_file(path: str) -> dict[str, Any] | None:
    """A study file's ``sweep:`` mapping as command-line values, or None for a plain scenario
    file. ``config`` is read relative to the study file."""
    data = read_yaml(path, "config")
    if not (isinstance(data, dict) and "sweep" in data):
        return None
    root = Node(data, path, "")
    node = root.child("sweep")
    config = node.string("config", "", max_len=4096)
    if not config:
        node.fail("config", "expected the scenario file to sweep, e.g. paper.yaml")
    vary = node.child("vary")
    ranges = []
    for key in [str(k) for k in vary.data]:
        value = vary.listing(
            key,
            [],
            lambda v: (
                len(v) in (2, 3) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
            ),
            "[LO, HI] or [LO, HI, N]",
        )
        ranges.append(parse_range(f"{key}={':'.join(str(x) for x in value)}", f"{path}: sweep.vary.{key}"))
    vary.finish()
    tol = node.child("tolerance")
    out: dict[str, Any] = {
        "config": str(Path(path).parent / config),
        "ranges": tuple(ranges),
        "samples": int(node.number("samples", 100, positive=True)),
        "grid": node.boolean("grid", False),
        "sampling": node.choice("sampling", "lhs", SAMPLINGS),
        "seed": int(node.number("seed", 0, minimum=0)),
        "tolerance": Tolerance(
            tol.number("steady_m", 0.01, positive=True), tol.number("peak_m", 0.25, positive=True)
        ),
        "followers": node.choice("followers", "point-mass", ("point-mass", "quadrotor"))
        if node.has("followers")
        else None,
        "duration_s": node.optional_number("duration_s", minimum=0.001),
    }
    tol.finish()
    node.finish()
    root.finish()
    try:
        check_spec(SweepSpec(**out))
    except QuadlinkError as exc:
        raise QuadlinkError(f"{path}: sweep: {exc}") from None
    return out
