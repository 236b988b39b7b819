"""Gain profiles. ``PAPER`` is the paper's Section 4 set; ``REAL_LINK`` the one for links with
10-50 ms of delay (DESIGN.md s6: mu and k scaled by 0.7)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .ismc import IsmcGains
from .pd import PdGains
from .rise import RiseGains


@dataclass(frozen=True)
class GainSet:
    """Everything the paper's controllers need.

    position: outer-loop RISE (lambda, sigma, Ks1, beta1); out in N.
    attitude: inner-loop RISE (gamma, delta, Ks2, beta2); out in N m.
    formation: follower ISMC (mu, k, c, eps); out in m/s^2.
    td_r: tracking-differentiator speed r_phi [rad/s^2].
    pd_position, pd_attitude, pd_formation: the Section 5 baseline, per loop.
    """

    position: RiseGains
    attitude: RiseGains
    formation: IsmcGains
    td_r: float
    pd_position: PdGains
    pd_attitude: PdGains
    pd_formation: PdGains


_PD = PdGains(kp=np.array([14.0, 14.0, 8.0]), kd=np.array([5.0, 5.0, 3.0]))

PAPER = GainSet(
    position=RiseGains(
        lam=np.array([2.0, 2.0, 1.5]),
        sigma=np.array([1.0, 1.0, 1.5]),
        ks=np.array([4.0, 4.0, 12.0]),
        beta=np.array([3.0, 3.0, 4.0]),
    ),
    attitude=RiseGains(
        lam=np.array([50.0, 50.0, 15.0]),
        sigma=np.array([50.0, 50.0, 20.0]),
        ks=np.array([10.0, 5.0, 10.0]),
        beta=np.array([4.0, 5.0, 10.0]),
    ),
    formation=IsmcGains(
        mu=np.array([26.0, 26.0, 13.0]),
        k=np.array([10.0, 7.0, 10.0]),
        c=np.array([4.0, 4.0, 4.0]),
        eps=np.array([1.0, 1.0, 1.0]),
    ),
    td_r=1.0,
    pd_position=_PD,
    pd_attitude=_PD,
    pd_formation=_PD,
)

REAL_LINK = replace(
    PAPER,
    formation=IsmcGains(
        mu=PAPER.formation.mu * 0.7,
        k=PAPER.formation.k * 0.7,
        c=PAPER.formation.c,
        eps=PAPER.formation.eps,
    ),
)

PROFILES: dict[str, GainSet] = {"paper": PAPER, "real-link": REAL_LINK}
