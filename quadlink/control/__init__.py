"""The paper's control laws: pure math on numpy arrays, no I/O and no clock.

Every law takes time steps from the caller and works on a batch of vehicles (first axis).
"""

from quadlink.control.jit import JIT_ENABLED, inline_kernel, kernel

from .attitude import AttitudeRise
from .differentiator import TrackingDifferentiator
from .follower import FollowerIsmc
from .gains import PAPER, PROFILES, REAL_LINK, GainSet
from .inverter import invert, limit_thrust_vector, thrust_vector
from .ismc import Ismc, IsmcGains
from .leader import LeaderRise, Limits
from .pd import PdGains
from .rise import Rise, RiseGains

__all__ = [
    "JIT_ENABLED",
    "PAPER",
    "PROFILES",
    "REAL_LINK",
    "AttitudeRise",
    "FollowerIsmc",
    "GainSet",
    "Ismc",
    "IsmcGains",
    "LeaderRise",
    "Limits",
    "PdGains",
    "Rise",
    "RiseGains",
    "TrackingDifferentiator",
    "inline_kernel",
    "invert",
    "kernel",
    "limit_thrust_vector",
    "thrust_vector",
]
