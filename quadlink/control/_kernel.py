"""Compile the control kernels with numba when it is there.

The laws are written once, as plain numpy functions on arrays whose first axis is the
vehicle. Compiled, the same functions run inside the offline simulator's fused loop and keep
the flight loop's per-tick cost low; without numba (or with ``QUADLINK_NO_JIT=1``, handy for
debugging and coverage) they run as ordinary numpy code with identical results.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

# numba's on-disk cache checks only the timestamp of a function's own file, so a kernel whose
# callee changed in another module would load stale machine code. Keying the cache folder
# on the text of every module that holds kernels makes any edit start a fresh cache.
_KERNEL_DIRS = ("quadlink/control", "quadlink/sim", "sitl_mock")


def _source_digest() -> str:
    root = Path(__file__).resolve().parents[2]
    h = hashlib.sha256()
    for d in _KERNEL_DIRS:
        for f in sorted((root / d).glob("*.py")):
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _cache_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return str(Path(base) / "quadlink" / f"numba-{_source_digest()}")


_njit: Any
try:
    if os.environ.get("QUADLINK_NO_JIT"):
        raise ImportError
    # Full LLVM optimization (level 3) doubles compile time here and buys no speed: these
    # kernels are bound by array allocation, not arithmetic.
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
    return _njit(cache=True, fastmath=False)(fn)  # type: ignore[no-any-return]
