# Film the car from 4 m to its left, 3 m up, the camera on it (issue 12; docs/RESULTS.md "Follow offsets").
#   chase sim --scenario random --config docs/presets/offset-beside.yaml
planner:
  yaw_mode: car
  offset:
    frame: car
    left_m: 4.0
    up_m: 3.0
camera:
  gimbal: true
