# Lockstep flights for the fault detector: a scripted companion flies slow body-rate segments
# for 60 s. The same flight and seed with a failing roll gyro (bias 1 rad/s) from 20 to 22 s.
name: daemon_gyro_bias
seed: 5
duration_s: 60
vehicle:
  autopilot: px4
  rate_time_constant_s: [0.05, 0.05, 0.1]
  offboard_timeout_s: 1.0
telemetry:
  attitude_rate_hz: 100
sensors:
  gyro_noise_rad_s: 0.005
  attitude_noise_rad: 0.002
offboard:
  sender_sysid: 255
  sender_compid: 190
  rate_hz: 50
  arm_s: 0.5
  mode_s: 0.6
  mode: OFFBOARD
  disarm_s: null
  segments:
    - {start_s: 0.2, end_s: 5.0, p_rad_s: 0.1, q_rad_s: 0.0, r_rad_s: 0.0, thrust: 0.5, type_mask: 128}
    - {start_s: 5.0, end_s: 10.0, p_rad_s: -0.1, q_rad_s: 0.05, r_rad_s: 0.0, thrust: 0.5, type_mask: 128}
    - {start_s: 10.0, end_s: 15.0, p_rad_s: 0.1, q_rad_s: -0.05, r_rad_s: 0.1, thrust: 0.5, type_mask: 128}
    - {start_s: 15.0, end_s: 20.0, p_rad_s: -0.1, q_rad_s: 0.0, r_rad_s: -0.1, thrust: 0.5, type_mask: 128}
    - {start_s: 20.0, end_s: 25.0, p_rad_s: 0.0, q_rad_s: 0.1, r_rad_s: 0.05, thrust: 0.5, type_mask: 128}
    - {start_s: 25.0, end_s: 30.0, p_rad_s: 0.0, q_rad_s: -0.1, r_rad_s: -0.05, thrust: 0.5, type_mask: 128}
    - {start_s: 30.0, end_s: 35.0, p_rad_s: 0.1, q_rad_s: 0.0, r_rad_s: 0.0, thrust: 0.5, type_mask: 128}
    - {start_s: 35.0, end_s: 40.0, p_rad_s: -0.1, q_rad_s: 0.05, r_rad_s: 0.0, thrust: 0.5, type_mask: 128}
    - {start_s: 40.0, end_s: 45.0, p_rad_s: 0.1, q_rad_s: -0.05, r_rad_s: 0.1, thrust: 0.5, type_mask: 128}
    - {start_s: 45.0, end_s: 50.0, p_rad_s: -0.1, q_rad_s: 0.0, r_rad_s: -0.1, thrust: 0.5, type_mask: 128}
    - {start_s: 50.0, end_s: 55.0, p_rad_s: 0.0, q_rad_s: 0.1, r_rad_s: 0.05, thrust: 0.5, type_mask: 128}
    - {start_s: 55.0, end_s: 60.0, p_rad_s: 0.0, q_rad_s: -0.1, r_rad_s: -0.05, thrust: 0.5, type_mask: 128}
faults:
  - {kind: bias, sensor: gyro, axes: [roll], value: 1.0, start_s: 20.0, end_s: 22.0}
