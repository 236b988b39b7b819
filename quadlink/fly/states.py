"""What a vehicle is doing, from the flight's side (``FlightVehicle.state``)."""

WAITING = "waiting"  # connected, not yet flying our setpoints
FLYING = "flying"  # in offboard, following our setpoints
LOST = "lost"  # telemetry older than its timeout: no setpoints
RELEASED = "released"  # left offboard (pilot, autopilot failsafe): never fought
HOLDING = "holding"  # told to hold by a formation failsafe
LANDING = "landing"
LANDED = "landed"
