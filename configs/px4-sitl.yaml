# The formation against real PX4 SITL instances (PX4 >= 1.14, the SIH quadrotor), one per
# vehicle, on their usual offboard ports: instance i sends MAVLink to 14540 + i. SITL boots
# facing north, and quadlink holds the leader's heading at mission start (no reference yaw
# below), so the hexagon is laid out around a north-facing leader: start each instance at its
# slot (east, north in metres; lat/lon from the home 47.397742, 8.545594, 488 m, WGS-84):
#
#   i  vehicle     slot [east, north]   lat, lon
#   0  leader      [ 0.000,  0.000]     47.3977420, 8.5455940
#   1  follower1   [-3.000,  5.196]     47.3977887, 8.5455543
#   2  follower2   [ 3.000,  5.196]     47.3977887, 8.5456337
#   3  follower3   [ 6.000,  0.000]     47.3977420, 8.5456735
#   4  follower4   [ 3.000, -5.196]     47.3976953, 8.5456337
#   5  follower5   [-3.000, -5.196]     47.3976953, 8.5455543
#   6  follower6   [-6.000,  0.000]     47.3977420, 8.5455145
#
# e.g. instance 1, in a folder of its own (DESIGN.md s8 builds PX4 on this kind of machine):
#
#   PX4_SYS_AUTOSTART=10040 PX4_SIMULATOR=sihsim PX4_HOME_LAT=47.3977887 PX4_HOME_LON=8.5455543 \
#     PX4_HOME_ALT=488 build/px4_sitl_default/bin/px4 -i 1 -d build/px4_sitl_default/etc
#
# (PX4 versions whose SIH ignores PX4_HOME_*: PX4_PARAM_SIH_LOC_LAT0 / _LON0 instead.) Without
# PX4, the same fleet from sitl_mock, its vehicles responding like PX4's (attitude, thrust,
# readiness: ready about 5 s after boot):
#
#   sitl-mock --personality px4 --scenario configs/sitl-mock-hexagon.yaml
#
# then:  quadlink check --config configs/px4-sitl.yaml && quadlink fly --config configs/px4-sitl.yaml
# PX4 runs its own attitude controller (it takes no torque over MAVLink): quadlink sends
# SET_ATTITUDE_TARGET in OFFBOARD at 50 Hz, and gains: auto slows the paper's outer loops for
# PX4's attitude response (DESIGN.md s6; quadlink characterize measures a vehicle's). Each
# vehicle's hover throttle is read from MPC_THR_HOVER; its origin in the world from
# HOME_POSITION (world.frame: gps); fly waits for each estimate (timeouts.preflight_s).
name: px4-sitl
duration_s: 100
controller: rise
followers_model: quadrotor
gains: auto                 # the paper's loops, slowed for the vehicles' attitude response
attitude:
  loop: autopilot           # PX4's own attitude controller
  # model: {dead_time_s: 0.081, time_constant_s: 0.143}   # or quadlink characterize's
  # identify: true          # measure each vehicle's response after the take-off instead

rates: {outer_hz: 50, attitude_hz: 1000, plant_hz: 1000}
limits:
  max_tilt_deg: 35
  thrust_min_weight: 0.3
  thrust_max_weight: 1.8
  geofence_enu_m: {min: [-20, -20, -0.5], max: [20, 20, 15]}
  min_separation_m: 2.0
  leader_tolerance_m: 0.1   # above this for tolerance_time_s: NOT OK (exit 1), naming the vehicle
  formation_tolerance_m: 0.1
  tolerance_time_s: 3

reference: {kind: line, start_enu_m: [0, 0, 0], velocity_enu_m_s: [0, 0, 0.05]}  # heading: the leader's
formation: {kind: rotating_polygon, count: 6, radius_m: 6, rate_rad_s: 0.05}
disturbances: {preset: none}  # no simulated loads: the vehicles bring their own

vehicles:                   # the slots above (Eq. 66, turned to a north-facing leader)
  - {name: leader,    role: leader,   url: "udpin:0.0.0.0:14540", spawn_enu_m: [0, 0, 0]}
  - {name: follower1, role: follower, url: "udpin:0.0.0.0:14541", spawn_enu_m: [-3, 5.196, 0]}
  - {name: follower2, role: follower, url: "udpin:0.0.0.0:14542", spawn_enu_m: [3, 5.196, 0]}
  - {name: follower3, role: follower, url: "udpin:0.0.0.0:14543", spawn_enu_m: [6, 0, 0]}
  - {name: follower4, role: follower, url: "udpin:0.0.0.0:14544", spawn_enu_m: [3, -5.196, 0]}
  - {name: follower5, role: follower, url: "udpin:0.0.0.0:14545", spawn_enu_m: [-3, -5.196, 0]}
  - {name: follower6, role: follower, url: "udpin:0.0.0.0:14546", spawn_enu_m: [-6, 0, 0]}

flight:
  start: takeoff            # AUTO.TAKEOFF to 2.5 m first; the reference starts there
  takeoff_altitude_m: 2.5
  prediction: true
world: {frame: gps}
timeouts: {connect_s: 30, telemetry_s: 0.5, preflight_s: 30, disarm_s: 120}
failsafe: {leader_lost: hold_then_land, hold_s: 5, battery_min_pct: 30}
sim: none
logging: {dir: runs}
