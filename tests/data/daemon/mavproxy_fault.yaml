# The MAVProxy test's flight (real time): a PX4 vehicle armed at 0.5 s, hovering in STABILIZED,
# whose roll gyro gets a 1 rad/s bias at 15 s. The test starts this simulator only once MAVProxy
# listens and mavguard serves, so by then only the checks' calibration (300 armed ATTITUDE samples
# at 100 Hz: 3 s after arming) has to be done.
name: mavproxy_fault
seed: 4
duration_s: 70
vehicle:
  autopilot: px4
telemetry:
  attitude_rate_hz: 100
offboard:
  arm_s: 0.5
faults:
  - {kind: bias, sensor: gyro, axes: [roll], value: 1.0, start_s: 15.0, end_s: null}
