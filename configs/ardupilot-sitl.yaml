# The formation against real ArduPilot Copter SITL instances (>= 4.3), one per vehicle:
# instance i serves MAVLink on TCP 5760 + 10 i. SITL boots facing north (heading 0 below), and
# quadlink holds the leader's heading at mission start, so the hexagon is laid out around a
# north-facing leader: start each instance at its slot (WGS-84 from the home 47.397742,
# 8.545594, 488 m):
#
#   i  vehicle     slot [east, north]   --custom-location
#   0  leader      [ 0.000,  0.000]     47.3977420,8.5455940,488,0
#   1  follower1   [-3.000,  5.196]     47.3977887,8.5455543,488,0
#   2  follower2   [ 3.000,  5.196]     47.3977887,8.5456337,488,0
#   3  follower3   [ 6.000,  0.000]     47.3977420,8.5456735,488,0
#   4  follower4   [ 3.000, -5.196]     47.3976953,8.5456337,488,0
#   5  follower5   [-3.000, -5.196]     47.3976953,8.5455543,488,0
#   6  follower6   [-6.000,  0.000]     47.3977420,8.5455145,488,0
#
#   sim_vehicle.py -v ArduCopter -I 1 --custom-location=47.3977887,8.5455543,488,0 --no-mavproxy
#
# ArduPilot sends no local position until its EKF has an origin, 35-40 s after boot: quadlink
# waits for it (timeouts.preflight_s: 90 below), saying what it waits for. Without ArduPilot,
# the same fleet from sitl_mock, its vehicles responding like ArduPilot's (ready after 40 s):
#
#   sitl-mock --personality ardupilot --scenario configs/sitl-mock-hexagon.yaml --ready-after 40
#
# quadlink sets GUID_OPTIONS bit 3 (so that SET_ATTITUDE_TARGET thrust is thrust, not a climb
# rate), reads it back, and refuses to fly if it does not stick. The hover throttle is given
# here: ArduPilot's MOT_THST_HOVER says 0.39 where Copter SITL really hovers at about 0.355
# (DESIGN.md s8). gains: auto slows the paper's outer loops for ArduPilot's attitude response.
name: ardupilot-sitl
duration_s: 100
controller: rise
followers_model: quadrotor
gains: auto
attitude:
  loop: autopilot           # ArduPilot's AC_AttitudeControl
  # model: {dead_time_s: 0.063, time_constant_s: 0.143}   # or quadlink characterize's
  # identify: true

rates: {outer_hz: 50, attitude_hz: 1000, plant_hz: 1000}
limits:
  max_tilt_deg: 35
  thrust_min_weight: 0.3
  thrust_max_weight: 1.8
  geofence_enu_m: {min: [-20, -20, -0.5], max: [20, 20, 15]}
  min_separation_m: 2.0
  leader_tolerance_m: 0.1
  formation_tolerance_m: 0.1
  tolerance_time_s: 3

reference: {kind: line, start_enu_m: [0, 0, 0], velocity_enu_m_s: [0, 0, 0.05]}  # heading: the leader's
formation: {kind: rotating_polygon, count: 6, radius_m: 6, rate_rad_s: 0.05}
disturbances: {preset: none}

vehicles:
  - {name: leader,    role: leader,   url: "tcp:127.0.0.1:5760", autopilot: ardupilot, hover_throttle: 0.355, spawn_enu_m: [0, 0, 0]}
  - {name: follower1, role: follower, url: "tcp:127.0.0.1:5770", autopilot: ardupilot, hover_throttle: 0.355, spawn_enu_m: [-3, 5.196, 0]}
  - {name: follower2, role: follower, url: "tcp:127.0.0.1:5780", autopilot: ardupilot, hover_throttle: 0.355, spawn_enu_m: [3, 5.196, 0]}
  - {name: follower3, role: follower, url: "tcp:127.0.0.1:5790", autopilot: ardupilot, hover_throttle: 0.355, spawn_enu_m: [6, 0, 0]}
  - {name: follower4, role: follower, url: "tcp:127.0.0.1:5800", autopilot: ardupilot, hover_throttle: 0.355, spawn_enu_m: [3, -5.196, 0]}
  - {name: follower5, role: follower, url: "tcp:127.0.0.1:5810", autopilot: ardupilot, hover_throttle: 0.355, spawn_enu_m: [-3, -5.196, 0]}
  - {name: follower6, role: follower, url: "tcp:127.0.0.1:5820", autopilot: ardupilot, hover_throttle: 0.355, spawn_enu_m: [-6, 0, 0]}

flight:
  start: takeoff            # GUIDED take-off to 2.5 m first; the reference starts there
  takeoff_altitude_m: 2.5
world: {frame: gps}
timeouts: {connect_s: 30, telemetry_s: 0.5, preflight_s: 90, disarm_s: 120}
failsafe: {leader_lost: hold_then_land, hold_s: 5, battery_min_pct: 30}
sim: none
logging: {dir: runs}
