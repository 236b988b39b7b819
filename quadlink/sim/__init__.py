"""The offline, in-process simulator behind ``quadlink sim`` (no MAVLink)."""

from .runner import SimResult, Variation, simulate

__all__ = ["SimResult", "Variation", "simulate"]
