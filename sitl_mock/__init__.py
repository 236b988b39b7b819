"""sitl_mock: simulated PX4/ArduPilot quadrotors for quadlink's tests and demos.

``dynamics`` (the paper's plant, Eq. 6-9, batched RK4) and ``disturbances`` (Eq. 67-68) are
here now; the MAVLink-speaking fleet (``sitl-mock``) builds on them.
"""
