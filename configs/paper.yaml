# The paper's scenario (Sections 4-5): a leader climbing at 0.1 m/s (Eq. 64) and six
# followers in a rotating hexagon (Eq. 65) starting at Eq. (66), with the disturbances of
# Eq. (67). Run it with:  quadlink sim --config configs/paper.yaml
name: paper
duration_s: 100
controller: rise            # rise (RISE + RISE + ISMC) | pd (the Section 5 baseline)
followers_model: point-mass # point-mass (Eq. 52, as in the paper) | quadrotor
gains: paper                # the Section 4 gains; r_phi = 1

rates:                      # every controller is sampled and held (zero-order hold)
  outer_hz: 1000            # position RISE, inverter, ISMC
  attitude_hz: 1000         # differentiator + attitude RISE
  plant_hz: 1000            # RK4 step of the plant

limits:
  # The paper's follower pulse acts on all three axes and can only be ridden out by tilting
  # close to 90 degrees, so this scenario sets no tilt limit (flight configs do). null means
  # 90 degrees: any tilt, but thrust is never commanded pointing down.
  max_tilt_deg: null
  thrust_min_weight: 0.1    # in multiples of the vehicle's weight m g: rotors idle, and
                            # Eq. (11) stays away from its u = 0 singularity
  thrust_max_weight: 3.0

airframe:                   # Section 4; thrust_coeff and rotor_speed_max are ours (10 N a rotor)
  mass_kg: 0.65
  inertia_kg_m2: [7.5e-3, 7.5e-3, 1.3e-2]
  drag_linear_n_s_m: [0.01, 0.01, 0.01]
  drag_angular_n_m_s: [0.1, 0.1, 0.1]
  arm_m: 0.2
  torque_coeff: 3.1e-7
  thrust_coeff: 1.5e-6
  rotor_speed_max_rad_s: 2582
  # d_eta (0.85 N m on all three axes at once) needs more differential thrust than hover
  # leaves a one-way rotor; the paper's model has no rotor level. Reversible (3D) rotors,
  # f = K_T w |w|, fly it as printed. Set false to see what one-way rotors make of it.
  rotors_reversible: true
  airmode: true             # collective thrust may move to make room for torque (the paper
                            # has no rotor level: this leaves the torques the most room)

reference:                  # Eq. (64)
  kind: line
  start_enu_m: [0, 0, 0]
  velocity_enu_m_s: [0, 0, 0.1]
  yaw_deg: 0

formation:                  # Eq. (65); the followers spawn at their slots, Eq. (66)
  kind: rotating_polygon
  count: 6
  radius_m: 6
  rate_rad_s: 0.1

disturbances:
  preset: nominal           # nominal (Eq. 67) | increased (Eq. 68) | none
  leader_step: {enabled: true, time_s: 50, axes: xyz}
  leader_torque: {enabled: true, phase_s: 20, axes: xyz}
  follower_pulse: {enabled: true, centers_s: [10, 60], width_s: 0.1, axes: xyz}
  wind_enu_m_s: [0, 0, 0]
  mass_scale: 1.0
  inertia_scale: 1.0

output:
  record_hz: 200
