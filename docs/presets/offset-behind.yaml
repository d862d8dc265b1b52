# Film the car from 5 m behind, 3 m up, the camera on it (issue 12; docs/RESULTS.md "Follow offsets").
#   chase sim --scenario circle --config docs/presets/offset-behind.yaml
# ArduPilot (GUIDED at stock WPNAV_ACCEL / PSC_JERK_XY): on a manoeuvring car a car-frame offset is not
# followed yet (random seeds lose the car at 4 m beside; docs/RESULTS.md "Follow offsets"): add
# `planner.offset.orbit_accel_max_m_s2: 1.0`, or use `frame: local`, until the heading tracker is jerk-limited.
planner:
  yaw_mode: car
  offset:
    frame: car
    behind_m: 5.0
    up_m: 3.0
camera:
  gimbal: true
