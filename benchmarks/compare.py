"""Benchmarks at two commits, side by side in one run. Run before any change to a hot path:

    python benchmarks/compare.py BASE HEAD [--bench sitl,sim] [--repeat 2] [-- BENCH_ARGS...]

BASE and HEAD are anything git names a commit by (a hash, a branch, HEAD~3); ``.`` is the
working tree as it is, uncommitted changes included. Each commit is checked out into a
temporary git worktree and each benchmark is run there with that commit's own script and
package, ``python benchmarks/bench_NAME.py ARGS``. The runs alternate (base, head, head, base,
...) so that a machine that slows down or speeds up during the comparison hurts both alike.
Each benchmark's printed table is read back; the best of the repeats of every figure (the
highest real-time factor or vehicle count, the lowest time) is shown for both commits with
the ratio HEAD / BASE and whether that is better or worse.

Only ratios measured in one run on one machine mean anything: machines here differ by 3x.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORKTREE = "."
NUMBER = re.compile(r"^(-?\d+(?:\.\d+)?)\s*(x|ms|s|vehicles)?$")
FLEET_IN_LABEL = re.compile(r"^(.*?):?\s+(\d+) vehicles$")  # 'largest fleet in real time: 46 vehicles'
SLOWER = ("wall", "[ms]", "[s]", "[us]", "latency", "cpu")  # a column where less is better
NOT_FIGURES = ("ticks", "others on core", "preempted", "lost", "simulated", "timesync")  # counts, context
# bench_fly's wall time is a flight's, start-up included: the first at a commit compiles its kernels
NOT_FIGURES_OF = {"fly": ("wall",)}
KEY_COLUMNS = ("autopilot", "vehicles")  # part of what a row is (bench_fly: one row per fleet size)


@dataclass(frozen=True)
class Figure:
    """One number a benchmark printed: its row, its column, and which way is better."""

    bench: str
    row: str
    column: str
    higher_is_better: bool


def parse_table(bench: str, text: str) -> dict[Figure, float]:
    """Every number in the tables a benchmark printed (a header row, a row of dashes, rows whose
    cells are two or more spaces apart), keyed by row label and column header."""
    lines = text.splitlines()
    out: dict[Figure, float] = {}
    for k in range(1, len(lines)):
        if not re.fullmatch(r"-+(\s{2,}-+)+", lines[k].strip()):
            continue
        header = re.split(r"\s{2,}", lines[k - 1].strip())
        for line in lines[k + 1 :]:
            cells = re.split(r"\s{2,}", line.strip())
            if len(cells) < 2 or not line.strip():
                break
            _row_figures(bench, header, cells, out)
    return out


def _row_figures(bench: str, header: list[str], cells: list[str], out: dict[Figure, float]) -> None:
    label = cells[0]
    fleet = FLEET_IN_LABEL.match(label)
    if fleet:  # the figure is in the label: the row is the same row at both commits
        out[Figure(bench, fleet.group(1), "vehicles", True)] = float(fleet.group(2))
        return  # (its real-time factor is 1 by construction)
    for column, cell in zip(header[1:], cells[1:], strict=False):
        if column.lower() in KEY_COLUMNS:
            label += f", {cell} {column.lower()}"
    for column, cell in zip(header[1:], cells[1:], strict=False):
        m = NUMBER.match(cell)
        skip = (*NOT_FIGURES, *NOT_FIGURES_OF.get(bench, ()))
        if not m or column.lower() in KEY_COLUMNS or any(w in column.lower() for w in skip):
            continue
        unit = m.group(2) or ""
        lower = unit in ("ms", "s") or any(w in column.lower() for w in SLOWER)
        higher = unit in ("x", "vehicles") or not lower
        out[Figure(bench, label, column, higher)] = float(m.group(1))


def resolve(rev: str) -> str:
    if rev == WORKTREE:
        return WORKTREE
    done = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}"],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        raise SystemExit(f"compare: error: {rev!r} is not a commit of {ROOT}")
    return done.stdout.strip()


@contextlib.contextmanager
def checked_out(commit: str, where: Path) -> Iterator[Path]:
    """The commit's tree in a git worktree at where, removed afterwards (the working tree: as is)."""
    if commit == WORKTREE:
        yield ROOT
        return
    added = subprocess.run(
        ["git", "-C", str(ROOT), "worktree", "add", "--detach", "--quiet", str(where), commit],
        capture_output=True,
        text=True,
    )
    if added.returncode != 0:
        why = (added.stderr.strip().splitlines() or ["git worktree add failed"])[-1]
        raise SystemExit(f"compare: error: cannot check out {commit[:12]}: {why}")
    try:
        yield where
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(where)], check=False)


def run_bench(tree: Path, bench: str, args: list[str]) -> str:
    script = tree / "benchmarks" / f"bench_{bench}.py"
    if not script.is_file():
        raise RuntimeError(f"{script.relative_to(tree)} does not exist at this commit")
    env = {**os.environ, "PYTHONPATH": str(tree)}
    # In a session of its own: whatever the benchmark starts (a simulator, a flight) is
    # stopped with it, however this comparison ends.
    proc = subprocess.Popen(
        [sys.executable, str(script), *args],
        cwd=tree,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        out, err = proc.communicate()
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    if proc.returncode != 0:
        tail = (err or out).strip().splitlines()[-1:] or ["(no output)"]
        raise RuntimeError(f"bench_{bench}.py exited {proc.returncode}: {tail[0]}")
    return out


def best(values: list[float], higher: bool) -> float:
    return max(values) if higher else min(values)


def print_comparison(names: tuple[str, str], runs: dict[str, dict[Figure, list[float]]]) -> int:
    """The table; returns how many figures got worse by more than 10 %."""
    base, head = names
    figures = [f for f in runs[base] if f in runs[head]]
    rows = [["benchmark", "case", "figure", base, head, "head/base", ""]]
    worse = 0
    for f in figures:
        b = best(runs[base][f], f.higher_is_better)
        h = best(runs[head][f], f.higher_is_better)
        if b <= 0.0 or h <= 0.0:  # a ratio of nothing: shown, not judged
            rows.append([f.bench, f.row, f.column, f"{b:g}", f"{h:g}", "-", "n/a"])
            continue
        ratio = h / b
        gain = ratio if f.higher_is_better else 1.0 / ratio
        verdict = "same" if abs(gain - 1.0) < 0.05 else ("better" if gain > 1.0 else "WORSE")
        worse += gain < 0.9
        rows.append([f.bench, f.row, f.column, f"{b:g}", f"{h:g}", f"{ratio:.2f}", verdict])
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for k, r in enumerate(rows):
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
        if k == 0:
            print("  ".join("-" * w for w in widths))
    for f in runs[base]:
        if f not in runs[head]:
            print(f"(only at {base}: bench_{f.bench} {f.row!r} {f.column!r})")
    for f in runs[head]:
        if f not in runs[base]:
            print(f"(only at {head}: bench_{f.bench} {f.row!r} {f.column!r})")
    return worse


def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("base", help="the commit compared against (or . for the working tree)")
    ap.add_argument("head", help="the commit measured (or . for the working tree)")
    ap.add_argument("--bench", default="sitl", help="benchmarks/bench_NAME.py to run, comma-separated")
    ap.add_argument("--repeat", type=int, default=2, help="runs of each benchmark at each commit")
    argv = sys.argv[1:]
    cut = argv.index("--") if "--" in argv else len(argv)
    ns = ap.parse_args(argv[:cut])
    ns.args = argv[cut + 1 :]  # after --: passed to every benchmark
    ns.benches = [b.strip() for b in ns.bench.split(",") if b.strip()]
    if ns.repeat < 1:
        ap.error(f"--repeat: expected at least 1, got {ns.repeat}")
    if not ns.benches:
        ap.error("--bench: expected benchmark names such as sitl,sim")
    return ns


def main() -> int:
    ns = parse_args()
    # kill, hang-up and Ctrl-C alike leave through the finally blocks: no worktree is left
    # registered, no benchmark left running
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    signal.signal(signal.SIGHUP, lambda *_: sys.exit(129))
    commits = (resolve(ns.base), resolve(ns.head))
    names = (ns.base, ns.head) if ns.base != ns.head else (f"{ns.base} (base)", f"{ns.head} (head)")
    runs: dict[str, dict[Figure, list[float]]] = {n: {} for n in names}
    with tempfile.TemporaryDirectory(prefix="quadlink_compare_") as tmp, contextlib.ExitStack() as stack:
        where = [Path(tmp) / f"{k}-{c[:12]}" for k, c in enumerate(commits)]
        trees = [stack.enter_context(checked_out(c, w)) for c, w in zip(commits, where, strict=True)]
        for rep in range(ns.repeat):
            order = [0, 1] if rep % 2 == 0 else [1, 0]
            for bench in ns.benches:
                for k in order:
                    print(f"  bench_{bench} at {names[k]} (run {rep + 1}/{ns.repeat}) ...", flush=True)
                    try:
                        text = run_bench(trees[k], bench, ns.args)
                    except RuntimeError as e:
                        print(f"compare: error: {names[k]}: {e}", file=sys.stderr)
                        return 1
                    except KeyboardInterrupt:
                        print("compare: interrupted", file=sys.stderr)
                        return 130
                    for f, value in parse_table(bench, text).items():
                        runs[names[k]].setdefault(f, []).append(value)
    print()
    worse = print_comparison(names, runs)
    return 1 if worse else 0


if __name__ == "__main__":
    sys.exit(main())
