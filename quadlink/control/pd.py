"""The PD baseline of the paper's Section 5: out = Kp e + Kd de/dt in every loop."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from quadlink.control.jit import Elem, inline_kernel

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PdGains:
    """Diagonal gains, shape (3,) each (paper: Kp = diag(14, 14, 8), Kd = diag(5, 5, 3))."""

    kp: Array
    kd: Array

    def __post_init__(self) -> None:
        for name in ("kp", "kd"):
            value = np.asarray(getattr(self, name), dtype=np.float64).reshape(3)
            object.__setattr__(self, name, value)


@inline_kernel
def pd_step(e: Elem, e_dot: Elem, kp: Elem, kd: Elem) -> Elem:
    """Kp e + Kd de/dt on values or (n, 3) arrays."""
    return kp * e + kd * e_dot
