# The MAVProxy test's flight (real time): a PX4 vehicle armed at 0.5 s, hovering in STABILIZED,
# whose roll gyro gets a 1 rad/s bias at 45 s: the daemon and MAVProxy have started (slowly on a loaded machine) and the checks have calibrated by then.
name: mavproxy_fault
seed: 4
duration_s: 100
vehicle:
  autopilot: px4
telemetry:
  attitude_rate_hz: 100
offboard:
  arm_s: 0.5
faults:
  - {kind: bias, sensor: gyro, axes: [roll], value: 1.0, start_s: 45.0, end_s: null}
