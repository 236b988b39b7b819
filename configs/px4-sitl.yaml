# The formation against real PX4 SITL instances (PX4 >= 1.14), one per vehicle, on their
# usual offboard ports: instance i sends MAVLink to 14540 + i. Start them at the slots
# below (east, north in metres), e.g. for instance 1 of the hexagon:
#
#   PX4_SYS_AUTOSTART=4001 PX4_GZ_MODEL_POSE="5.196,3" ./build/px4_sitl_default/bin/px4 -i 1
#
# then:  quadlink check --config configs/px4-sitl.yaml && quadlink fly --config configs/px4-sitl.yaml
# PX4 runs its own attitude controller here (it takes no torque over MAVLink); quadlink sends
# SET_ATTITUDE_TARGET in OFFBOARD at 50 Hz. Each vehicle's hover throttle is read from
# MPC_THR_HOVER; its origin in the world frame from HOME_POSITION (world.frame: gps).
name: px4-sitl
duration_s: 100
controller: rise
followers_model: quadrotor
gains: real-link            # ISMC mu, k x 0.7: real links have 10-50 ms (DESIGN.md s6)

rates: {outer_hz: 50, attitude_hz: 1000, plant_hz: 1000}
limits:
  max_tilt_deg: 35
  thrust_min_weight: 0.3
  thrust_max_weight: 1.8
  geofence_enu_m: {min: [-20, -20, -0.5], max: [20, 20, 15]}
  min_separation_m: 2.0

reference: {kind: line, start_enu_m: [0, 0, 0], velocity_enu_m_s: [0, 0, 0.05], yaw_deg: 0}
formation: {kind: rotating_polygon, count: 6, radius_m: 6, rate_rad_s: 0.05}
disturbances: {preset: none}  # no simulated loads: the vehicles bring their own

vehicles:                   # slots of the hexagon at t = 0 (Eq. 66)
  - {name: leader,    role: leader,   url: "udpin:0.0.0.0:14540", spawn_enu_m: [0, 0, 0]}
  - {name: follower1, role: follower, url: "udpin:0.0.0.0:14541", spawn_enu_m: [5.196, 3, 0]}
  - {name: follower2, role: follower, url: "udpin:0.0.0.0:14542", spawn_enu_m: [5.196, -3, 0]}
  - {name: follower3, role: follower, url: "udpin:0.0.0.0:14543", spawn_enu_m: [0, -6, 0]}
  - {name: follower4, role: follower, url: "udpin:0.0.0.0:14544", spawn_enu_m: [-5.196, -3, 0]}
  - {name: follower5, role: follower, url: "udpin:0.0.0.0:14545", spawn_enu_m: [-5.196, 3, 0]}
  - {name: follower6, role: follower, url: "udpin:0.0.0.0:14546", spawn_enu_m: [0, 6, 0]}

flight:
  start: takeoff            # AUTO.TAKEOFF to 2.5 m first; the reference starts there
  takeoff_altitude_m: 2.5
  prediction: true
world: {frame: gps}
timeouts: {connect_s: 30, telemetry_s: 0.5, preflight_s: 30, disarm_s: 120}
failsafe: {leader_lost: hold_then_land, hold_s: 5, battery_min_pct: 30}
sim: none
logging: {dir: runs}
