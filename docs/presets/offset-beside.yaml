# Film the car from 4 m to its left, 3 m up, the camera on it (issue 12; docs/RESULTS.md "Follow offsets").
#   chase sim --scenario random --config docs/presets/offset-beside.yaml
# ArduPilot (GUIDED at stock WPNAV_ACCEL / PSC_JERK_XY): on a manoeuvring car the offset point's orbit
# acceleration on top of the car's own is more than GUIDED follows; add `planner.offset.orbit_accel_max_m_s2: 1.0`
# and `orbit_jerk_max_m_s3: 1.0` (docs/RESULTS.md "Offsets, third pass": random 4 m beside, no seed lost).
planner:
  yaw_mode: car
  offset:
    frame: car
    left_m: 4.0
    up_m: 3.0
camera:
  gimbal: true
