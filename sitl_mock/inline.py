"""``inline_kernel``: a kernel compiled into its caller, for the per-step helpers of the fleet loop.

Numba compiles a kernel called from another as a function of its own; called once per physics
step and vehicle batch with the fleet's tuples of arrays, the call itself (every array handed
over, referenced and released) cost as much as the work: ``vehicle.advance_path`` ran 40 % slower
with its two per-step helpers as calls. Inlined at numba's IR level, the loop is one function
again. Without numba (``QUADLINK_NO_JIT``) it is the plain function, like ``kernel``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from quadlink.control import JIT_ENABLED

F = TypeVar("F", bound=Callable[..., Any])


def inline_kernel(fn: F) -> F:
    if not JIT_ENABLED:
        return fn
    import numba

    return numba.njit(inline="always", cache=True, fastmath=False)(fn)  # type: ignore[return-value]
