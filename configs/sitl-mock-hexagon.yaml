# A sitl_mock scenario (sitl-mock --scenario): seven vehicles standing as real SITL instances
# would for configs/px4-sitl.yaml and configs/ardupilot-sitl.yaml, facing north as SITL boots,
# on the paper's hexagon (Eq. 66) around a north-facing leader, at the configs' home.
#
#   sitl-mock --personality px4 --scenario configs/sitl-mock-hexagon.yaml
#   sitl-mock --personality ardupilot --scenario configs/sitl-mock-hexagon.yaml --ready-after 40
vehicles:
  - {spawn_enu_m: [0, 0, 0], yaw_deg: 0}
  - {spawn_enu_m: [-3, 5.196, 0], yaw_deg: 0}
  - {spawn_enu_m: [3, 5.196, 0], yaw_deg: 0}
  - {spawn_enu_m: [6, 0, 0], yaw_deg: 0}
  - {spawn_enu_m: [3, -5.196, 0], yaw_deg: 0}
  - {spawn_enu_m: [-3, -5.196, 0], yaw_deg: 0}
  - {spawn_enu_m: [-6, 0, 0], yaw_deg: 0}
home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488}
attitude: autopilot         # each vehicle flies its personality's own attitude and thrust path
