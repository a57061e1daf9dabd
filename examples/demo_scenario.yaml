# The demo's vehicle (examples/demo.py): PX4-flavoured, driven over the link through mavguard
# by a scripted offboard client. A failing roll gyro (bias 1 rad/s) from 9 to 11 s, then no
# ATTITUDE at all from 13 to 14 s (stale telemetry).
name: demo
seed: 3
duration_s: null
vehicle:
  autopilot: px4
  rate_time_constant_s: [0.05, 0.05, 0.1]
  offboard_timeout_s: 1.0
telemetry:
  attitude_rate_hz: 100
sensors:
  gyro_noise_rad_s: 0.005
  attitude_noise_rad: 0.002
faults:
  - {kind: bias, sensor: gyro, axes: [roll], value: 1.0, start_s: 9.0, end_s: 11.0}
  - {kind: dropout, start_s: 13.0, end_s: 14.0}
offboard: null
