"""quadlink: an offboard RISE + ISMC formation controller for PX4 and ArduPilot quadrotors."""

__version__ = "0.1.0"
