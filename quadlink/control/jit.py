"""Compile the control kernels with numba when it is there.

The laws are written once, as plain numpy functions of a value or an array alike (``Elem``)
or of one vehicle's row; the kernels the flight loop calls apply them to arrays whose first
axis is the vehicle. Compiled, the same functions run inside the offline simulator's fused
loop, one element at a time, and keep the flight loop's per-tick cost low; without numba (or
with ``QUADLINK_NO_JIT=1``, handy for debugging and coverage) they run as ordinary numpy code
with the same results.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

F = TypeVar("F", bound=Callable[..., Any])

# An elementwise law is written once for a value or an array of values alike (numpy's
# operators and ufuncs take both, compiled or not): the flight loop's kernels call it on
# (n, 3) arrays, the offline simulator's fused loop on one element at a time, which
# allocates nothing (an array expression in a compiled loop allocates its result).
Elem = TypeVar("Elem", float, NDArray[np.float64])

# numba's on-disk cache checks only the timestamp of a function's own file, so a kernel whose
# callee changed in another module would load stale machine code. Keying the cache folder
# on the text of every module that holds kernels makes any edit start a fresh cache.
# quadlink/logs/tlog_frames.py is not listed: its kernels call and read only their own module,
# which numba's check covers, and listing it would recompile all of these at an edit there.
_KERNEL_FILES = (
    "quadlink/control/*.py",
    "quadlink/sim/engine.py",
    "quadlink/sim/link.py",
    "quadlink/sim/response.py",
    "quadlink/plant/dynamics.py",
    "quadlink/plant/disturbances.py",
    "sitl_mock/vehicle.py",
    "sitl_mock/attitude.py",
    "sitl_mock/quaternion.py",
    "sitl_mock/px4_attitude.py",
    "sitl_mock/ardupilot_attitude.py",
    "sitl_mock/motors.py",
)
_KEEP_CACHES = 4
# Modules under those patterns that no kernel compiles or reads a constant of (numba freezes
# the globals a kernel reads, so a module of constants must stay in the key).
_NO_KERNELS = frozenset({"response.py", "gain_rule.py", "gains.py", "stability.py"})


def _source_digest() -> str:
    root = Path(__file__).resolve().parents[2]
    h = hashlib.sha256()
    for pattern in _KERNEL_FILES:
        for f in sorted(root.glob(pattern)):
            if f.name in _NO_KERNELS:
                continue  # plain Python the kernels never see: editing it keeps the cache
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _cache_dir() -> str:
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "quadlink"
    here = base / f"numba-{_source_digest()}"
    try:  # keep the few most recent caches; older sources will not come back often
        old = sorted(base.glob("numba-*"), key=lambda p: p.stat().st_mtime, reverse=True)
        for stale in [p for p in old if p != here][_KEEP_CACHES - 1 :]:
            shutil.rmtree(stale, ignore_errors=True)
        here.mkdir(parents=True, exist_ok=True)
        os.utime(here)
    except OSError:
        pass
    return str(here)


_njit: Any
try:
    if os.environ.get("QUADLINK_NO_JIT"):
        raise ImportError
    # Full LLVM optimization (level 3) costs half as much compile time again and buys no
    # speed: the simulator's loop allocates nothing a step and is bound by libm's sin, cos,
    # tanh and atan2 calls, which no optimization level makes cheaper (measured 2026-12-24).
    os.environ.setdefault("NUMBA_OPT", "1")
    import numba
    from numba import njit as _njit

    if not os.environ.get("NUMBA_CACHE_DIR"):
        setattr(numba.config, "CACHE_DIR", _cache_dir())  # noqa: B010 (not in its stubs)
except ImportError:  # pragma: no cover - exercised only without numba
    _njit = None

JIT_ENABLED = _njit is not None


def kernel(fn: F) -> F:
    """Compile ``fn`` (cached on disk) if numba is available, else return it unchanged."""
    if _njit is None:
        return fn
    # nogil: a simulation's long kernel calls leave the interpreter to other threads (``quadlink
    # sim`` imports its plotting library beside the run); the machine code is the same.
    return _njit(cache=True, fastmath=False, nogil=True)(fn)  # type: ignore[no-any-return]


def inline_kernel(fn: F) -> F:
    """A kernel compiled into its caller (numba inlines it at IR level), for per-step helpers
    of a hot loop: called as a kernel of its own once per physics step and vehicle batch with
    the fleet's tuples of arrays, the call itself (every array handed over, referenced and
    released) cost as much as the work (sitl_mock's ``advance_path`` ran 40 % slower). Without
    numba it is the plain function, like ``kernel``."""
    if _njit is None:
        return fn
    return _njit(inline="always", cache=True, fastmath=False)(fn)  # type: ignore[no-any-return]
