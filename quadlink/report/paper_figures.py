"""Figures like the paper's Fig. 5-10, drawn from recorded runs.

Each function takes one or more labelled runs, so a RISE and a PD run share axes.
Runs are duck-typed: anything with t (m,), names, roles, x (m, n, 12), err (m, n, 3),
v (m, n, 3), u (m, n) and tau (m, n, 3) in SI units.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

Run = tuple[str, Any]
STYLES = ("-", "--", ":", "-.")
AXIS = ("x", "y", "z")


def _leader(run: Any) -> int:
    return list(run.roles).index("leader")


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def formation_3d(runs: Sequence[Run], path: Path) -> Path:
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    for k, (label, r) in enumerate(runs):
        for i, name in enumerate(r.names):
            p = r.x[:, i, 0:3]
            ax.plot(
                p[:, 0],
                p[:, 1],
                p[:, 2],
                STYLES[k % 4],
                lw=1.4 if r.roles[i] == "leader" else 0.8,
                label=f"{name} ({label})" if len(runs) > 1 else name,
            )
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_zlabel("z up [m]")
    ax.set_title("Formation trajectory")
    ax.legend(fontsize=6, loc="upper left")
    return _save(fig, path)


def _per_axis(runs: Sequence[Run], path: Path, title: str, ylabel: str, series: Any) -> Path:
    fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    for k, (label, r) in enumerate(runs):
        y = series(r)
        for j, ax in enumerate(axes):
            ax.plot(r.t, y[:, j], STYLES[k % 4], lw=1, label=label)
            ax.set_ylabel(f"{AXIS[j]} {ylabel}")
            ax.grid(alpha=0.3)
    axes[0].set_title(title)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t [s]")
    return _save(fig, path)


def virtual_input(runs: Sequence[Run], path: Path) -> Path:
    return _per_axis(
        runs, path, "Leader virtual control input v (Eq. 26)", "v [N]", lambda r: r.v[:, _leader(r)]
    )


def leader_error(runs: Sequence[Run], path: Path) -> Path:
    return _per_axis(runs, path, "Leader tracking error xi_d - xi", "e [m]", lambda r: r.err[:, _leader(r)])


def control_inputs(runs: Sequence[Run], path: Path) -> Path:
    fig, axes = plt.subplots(4, 1, figsize=(8, 7), sharex=True)
    names = ("u [N]", "tau1 [N m]", "tau2 [N m]", "tau3 [N m]")
    for k, (label, r) in enumerate(runs):
        i = _leader(r)
        cols = (r.u[:, i], r.tau[:, i, 0], r.tau[:, i, 1], r.tau[:, i, 2])
        for ax, y, name in zip(axes, cols, names, strict=True):
            ax.plot(r.t, y, STYLES[k % 4], lw=0.8, label=label)
            ax.set_ylabel(name)
            ax.grid(alpha=0.3)
    axes[0].set_title("Leader control inputs (produced by the rotors)")
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t [s]")
    return _save(fig, path)


def follower_errors(runs: Sequence[Run], path: Path) -> Path:
    first = runs[0][1]
    followers = [i for i, role in enumerate(first.roles) if role == "follower"]
    cols = 3 if len(followers) > 4 else max(1, len(followers))
    rows = max(1, -(-len(followers) // cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.8 * rows), sharex=True, squeeze=False)
    for p, i in enumerate(followers):
        ax = axes[p // cols][p % cols]
        for k, (label, r) in enumerate(runs):
            for j in range(3):
                ax.plot(
                    r.t,
                    r.err[:, i, j],
                    STYLES[k % 4],
                    lw=0.8,
                    color=f"C{j}",
                    label=f"{AXIS[j]} ({label})" if len(runs) > 1 else AXIS[j],
                )
        ax.set_title(f"{first.names[i]} formation error")
        ax.set_ylabel("e [m]")
        ax.grid(alpha=0.3)
    for p in range(len(followers), rows * cols):
        axes[p // cols][p % cols].axis("off")
    axes[0][0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    return _save(fig, path)


FIGURES = (
    ("formation_3d", formation_3d),
    ("virtual_input", virtual_input),
    ("leader_error", leader_error),
    ("control_inputs", control_inputs),
    ("follower_errors", follower_errors),
)
_RUNS: Sequence[Run] = ()  # the runs a forked drawing process reads (inherited, never pickled)


def _draw(job: tuple[int, str]) -> str:
    k, path = job
    return str(FIGURES[k][1](_RUNS, Path(path)))


def all_figures(runs: Sequence[Run], out: Path, prefix: str = "", workers: int | None = None) -> list[Path]:
    """Every figure of a run (or of runs compared), as PNGs in out, the paper's order.

    The figures are drawn in parallel, one process each up to ``workers`` (default: the cores
    this process may use): drawing them costs more than the simulation. The processes are
    forked, so they read the runs where they are; where fork is not available, or with one
    worker, they are drawn here, one after the other. Either way they are the same files."""
    global _RUNS
    out.mkdir(parents=True, exist_ok=True)
    has_followers = any(role == "follower" for role in runs[0][1].roles)
    jobs = [
        (k, str(out / f"{prefix}{name}.png"))
        for k, (name, _) in enumerate(FIGURES)
        if name != "follower_errors" or has_followers
    ]
    n = min(len(jobs), workers if workers is not None else _cores())
    if n <= 1 or "fork" not in mp.get_all_start_methods():
        return [FIGURES[k][1](runs, Path(path)) for k, path in jobs]
    _RUNS = runs
    try:
        # the biggest first: the last to start is then a small one. A worker that dies (killed,
        # out of memory) fails the call (BrokenProcessPool) rather than hanging it.
        order = sorted(jobs, key=lambda j: FIGURES[j[0]][0] != "follower_errors")
        with ProcessPoolExecutor(n, mp_context=mp.get_context("fork"), initializer=_quiet_worker) as pool:
            done = dict(zip(order, pool.map(_draw, order), strict=True))
    finally:
        _RUNS = ()
    return [Path(done[j]) for j in jobs]


def _cores() -> int:
    if hasattr(os, "sched_getaffinity"):  # Linux: the cores this process may run on
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _quiet_worker() -> None:
    # Ctrl-C is the parent's to report: a drawing process finishes its figure, silently
    signal.signal(signal.SIGINT, signal.SIG_IGN)
