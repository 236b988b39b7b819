"""``gains:`` (a profile of ``quadlink.control.gains``, ``auto``, or a mapping that edits one)
and ``load_gains``, which reads the same key from a what-if's gains file.

Keys::

    gains: paper | real-link | auto
         | {profile: paper, td_r: ...,
            position:  {lambda, sigma, ks, beta},    # RISE, 3 numbers each
            attitude:  {gamma, delta, ks, beta},
            formation: {mu, k, c, eps, adapt},       # ISMC
            pd: {position: {kp, kd}, attitude: {kp, kd}, formation: {kp, kd}}}
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from quadlink.config.node import Node, Vec3
from quadlink.config.yamlfile import read_yaml
from quadlink.control.gains import PROFILES, GainSet
from quadlink.control.ismc import IsmcGains
from quadlink.control.pd import PdGains
from quadlink.control.rise import RiseGains

AUTO = "auto"  # gains derived per vehicle from its response (quadlink.control.gain_rule)
_NAMES = (*PROFILES, AUTO)
Array = NDArray[np.float64]


def load_gains(path: str | Path) -> tuple[GainSet, str]:
    """The ``gains`` key of a YAML file (a what-if's gains file, or a whole config whose gains
    are wanted): a profile name or a mapping, as in a config. Returns (gains, profile label)."""
    root = Node(read_yaml(path, "gains file"), str(path), "")
    if not root.has("gains"):
        root.fail("gains", "expected a 'gains' key: a profile name (paper, real-link) or a mapping")
    return read_gains(root)


def read_gains(root: Node) -> tuple[GainSet, str]:
    """(gains, label): a profile, ``auto`` (the paper's, to be slowed per vehicle) or a
    mapping that edits one; ``profile: auto`` edits the shape the rule then slows down."""
    given = root.name_or_child("gains", "paper", _NAMES, f"a profile name ({', '.join(_NAMES)}) or a mapping")
    if isinstance(given, str):
        return PROFILES.get(given, PROFILES["paper"]), given
    node = given
    profile = node.choice("profile", "paper", _NAMES)
    base = PROFILES.get(profile, PROFILES["paper"])
    position = _rise(node, "position", base.position, ("lambda", "sigma"))
    attitude = _rise(node, "attitude", base.attitude, ("gamma", "delta"))
    formation = _ismc(node, base.formation)
    pd = _pd(node, base)
    td_r = node.number("td_r", base.td_r, positive=True)
    node.finish()
    gains = GainSet(position, attitude, formation, td_r, *pd)
    return gains, f"{profile} (edited)"


def _gain(
    node: Node, name: str, base: Array, *, positive: bool = False, minimum: float | None = None
) -> Vec3:
    """A gain of 3 numbers, by default base's."""
    default = (float(base[0]), float(base[1]), float(base[2]))
    return node.vector(name, default, positive=positive, minimum=minimum)


def _rise(parent: Node, loop: str, base: RiseGains, names: tuple[str, str]) -> RiseGains:
    """One RISE loop's gains, base's where not given (names: the loop's lambda and sigma)."""
    if not parent.has(loop):
        return base
    node = parent.child(loop)
    lam = _gain(node, names[0], base.lam, minimum=0.0)
    sig = _gain(node, names[1], base.sigma, minimum=0.0)
    for key, vec in ((names[0], lam), (names[1], sig)):
        if not all(x > 0.5 for x in vec):
            node.fail(
                node.key(key), f"expected 3 numbers > 0.5 (the RISE stability condition), got {list(vec)}"
            )
    ks = _gain(node, "ks", base.ks, positive=True)
    beta = _gain(node, "beta", base.beta, minimum=0.0)
    node.finish()
    return RiseGains(lam=np.array(lam), sigma=np.array(sig), ks=np.array(ks), beta=np.array(beta))


def _ismc(parent: Node, base: IsmcGains) -> IsmcGains:
    """The formation ISMC's gains, base's where not given."""
    if not parent.has("formation"):
        return base
    f = parent.child("formation")
    gains = IsmcGains(
        mu=np.array(_gain(f, "mu", base.mu, positive=True)),
        k=np.array(_gain(f, "k", base.k, positive=True)),
        c=np.array(_gain(f, "c", base.c, minimum=0.0)),
        eps=np.array(_gain(f, "eps", base.eps, minimum=0.0)),
        adapt=np.array(_gain(f, "adapt", base.adapt, positive=True)),
    )
    f.finish()
    return gains


def _pd(parent: Node, base: GainSet) -> tuple[PdGains, PdGains, PdGains]:
    """(position, attitude, formation) PD baseline gains, base's where not given."""
    loops = {"position": base.pd_position, "attitude": base.pd_attitude, "formation": base.pd_formation}
    if not parent.has("pd"):
        return loops["position"], loops["attitude"], loops["formation"]
    p = parent.child("pd")
    for loop, gains in loops.items():
        if p.has(loop):
            q = p.child(loop)
            kp = _gain(q, "kp", gains.kp, minimum=0.0)
            loops[loop] = PdGains(kp=np.array(kp), kd=np.array(_gain(q, "kd", gains.kd, minimum=0.0)))
            q.finish()
    p.finish()
    return loops["position"], loops["attitude"], loops["formation"]
