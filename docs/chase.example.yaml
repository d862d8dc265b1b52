# chase.yaml: an example for a companion board wired to the autopilot's TELEM2 port.
#
# Install as /etc/chase/chase.yaml (docs/deploy.md). Only keys that differ from the defaults
# need to be here; `chase config --print-defaults` lists every key, docs/config.md explains
# each one, and `chase config --check /etc/chase/chase.yaml` checks this file before a flight.
# Units are in the key names: _m metres, _s seconds, _rad radians, _m_s m/s, _hz Hz.

link:
  # The autopilot on the board's UART (Raspberry Pi: /dev/ttyAMA0 or /dev/serial0;
  # Jetson: /dev/ttyTHS1). With mavlink-router in between, use udpin:0.0.0.0:14540 instead.
  connect: /dev/ttyAMA0:921600
  # The car on its own telemetry radio; leave "" when the car is heard on the autopilot's link.
  target: /dev/ttyUSB0:57600
  autopilot: auto          # auto | px4 | ardupilot (auto reads HEARTBEAT.autopilot)
  target_sysid: 2          # the car's MAVLink system id
  target_compid: 1
  setpoint_rate_hz: 50.0   # PX4 leaves offboard below 2 Hz; the companion never streams below 20
  signing_key_file: ""     # e.g. /etc/chase/signing.key to sign MAVLink 2 traffic

estimation:
  car:
    model: ctrv            # ctrv (turning car) | cv (constant velocity)
    pos_sigma_m: 2.0       # a GPS car: metres, not the 5 mm of a motion-capture hall

planner:
  predictor: ctrv          # paper | cv | ctrv
  follow_height_m: 5.0     # outdoors: well above the car and anything it drives past
  bounds:
    v_max_m_s: 8.0         # the car's top speed: sizes the terminal set B_f (V*N*dt)
  mpc:
    horizon: 20            # N steps of dt_s (the horizon N*dt_s also sizes B_f)
    limits:
      z_min_m: 3.0         # never lower than this above the car's ground

mission:
  coast_s: 1.0             # target stale: follow the prediction
  hold_s: 3.0              # prediction too old: hold position
  climb_s: 10.0            # held too long: climb to safe_altitude_m
  land_s: 30.0             # then the last step
  safe_altitude_m: 20.0    # above trees and lamp posts at the field
  last_step: return        # land | return (RTL)

log:
  runs_dir: /var/lib/chase/runs   # the service's StateDirectory (docs/chase.service)
  tlog: true

service:
  watchdog: true           # WATCHDOG=1 each healthy cycle (the unit sets WatchdogSec=2)
  on_sigterm: land         # land | hold | handback when the service is stopped in the air

safety:                    # the last gate before every setpoint (docs/config.md "safety")
  fence_radius_m: 300.0    # the field's radius around home
  alt_min_m: 2.0           # below z_min_m's chase height, above the ground
  alt_max_m: 60.0          # the site's ceiling
