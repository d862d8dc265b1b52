# Film the car from 5 m behind, 3 m up, the camera on it (issue 12; docs/RESULTS.md "Follow offsets").
#   chase sim --scenario circle --config docs/presets/offset-behind.yaml
# ArduPilot (GUIDED at stock WPNAV_ACCEL / PSC_JERK_XY) flies the orbit at orbit_accel_max_m_s2 1.5 and
# orbit_jerk_max_m_s3 1.0 (planner.flavour_tuning: auto; docs/RESULTS.md "Offsets, fourth pass").
planner:
  yaw_mode: car
  offset:
    frame: car
    behind_m: 5.0
    up_m: 3.0
camera:
  gimbal: true
