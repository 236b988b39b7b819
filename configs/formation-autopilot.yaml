# The shipped formation (configs/formation.yaml: the paper's leader and six quadrotor
# followers, Eq. 64-67, the follower pulses as a horizontal gust) with every vehicle flying
# PX4's own attitude controller instead of the paper's attitude RISE: what the formation does on
# a real autopilot's attitude response (DESIGN.md s6), with gains: auto slowing the paper's
# outer loops for it (quadlink.control.gain_rule).
#
#   quadlink fly --config configs/formation-autopilot.yaml
#
name: formation-autopilot
duration_s: 100
controller: rise
followers_model: quadrotor
gains: auto                 # the paper's loops slowed for PX4's attitude response
attitude: autopilot         # sitl_mock's PX4 personality flies PX4's attitude and rate loops

rates:
  outer_hz: 50              # position RISE + ISMC, one SET_ATTITUDE_TARGET per vehicle per tick
  attitude_hz: 2000         # TD + attitude RISE, on the vehicle (DESIGN.md s6: >= 2 kHz)
  plant_hz: 2000

limits:
  max_tilt_deg: 45
  thrust_min_weight: 0.1    # multiples of m g
  thrust_max_weight: 2.0    # PX4's full throttle at MPC_THR_HOVER = 0.5
  geofence_enu_m: {min: [-30, -30, -1], max: [30, 30, 30]}
  min_separation_m: 1.0

airframe:                   # as configs/paper.yaml: reversible rotors carry the paper's d_eta
  mass_kg: 0.65
  inertia_kg_m2: [7.5e-3, 7.5e-3, 1.3e-2]
  rotors_reversible: true
  airmode: true

reference: {kind: line, start_enu_m: [0, 0, 0], velocity_enu_m_s: [0, 0, 0.1], yaw_deg: 0}
formation: {kind: rotating_polygon, count: 6, radius_m: 6, rate_rad_s: 0.1}

disturbances:
  preset: nominal           # Eq. (67)
  leader_step: {enabled: true, time_s: 50, axes: xyz}
  leader_torque: {enabled: true, phase_s: 20, axes: xyz}
  follower_pulse: {enabled: true, centers_s: [10, 60], width_s: 0.1, axes: xy}

flight:
  start: ground             # ground: take off on the reference, as the paper | takeoff
  prediction: true          # predict each state over its measured loop delay
world:
  frame: gps                # each vehicle's origin from HOME_POSITION | offsets (origin_enu_m)
failsafe:
  leader_lost: hold_then_land
  hold_s: 5
sim:
  mode: embedded
  personality: px4         # px4 | ardupilot
  lockstep: true
  faults: ""                # e.g. "loss=0.1,delay=0.02,jitter=0.01" (sitl_mock --faults)
logging:
  dir: runs
