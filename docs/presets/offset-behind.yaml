# Film the car from 5 m behind, 3 m up, the camera on it (issue 12; docs/RESULTS.md "Follow offsets").
#   chase sim --scenario circle --config docs/presets/offset-behind.yaml
planner:
  yaw_mode: car
  offset:
    frame: car
    behind_m: 5.0
    up_m: 3.0
camera:
  gimbal: true
