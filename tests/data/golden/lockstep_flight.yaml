# The reference flight of tests/golden_decisions.py: 20 s in lockstep, gentle and hard body-rate
# segments (some the filter replaces, some it cannot certify), a roll-gyro bias from 12 to 13 s.
name: golden_lockstep
seed: 3
duration_s: 20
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
    - {start_s: 0.2, end_s: 3.0, p_rad_s: 0.1, q_rad_s: 0.0, r_rad_s: 0.0, thrust: 0.5, type_mask: 128}
    - {start_s: 3.0, end_s: 4.0, p_rad_s: 3.0, q_rad_s: 0.0, r_rad_s: 0.0, thrust: 0.5, type_mask: 128}
    - {start_s: 4.0, end_s: 5.0, p_rad_s: -3.0, q_rad_s: 0.5, r_rad_s: 0.0, thrust: 0.5, type_mask: 128}
    - {start_s: 5.0, end_s: 7.0, p_rad_s: 0.0, q_rad_s: 0.0, r_rad_s: 0.0, thrust: 0.5, type_mask: 128}
    - {start_s: 7.0, end_s: 8.0, p_rad_s: 1.5, q_rad_s: -2.4, r_rad_s: 1.0, thrust: 0.5, type_mask: 128}
    - {start_s: 8.0, end_s: 9.0, p_rad_s: -1.5, q_rad_s: 2.4, r_rad_s: -1.0, thrust: 0.5, type_mask: 128}
    - {start_s: 9.0, end_s: 10.0, p_rad_s: 4.0, q_rad_s: 4.0, r_rad_s: 3.0, thrust: 0.5, type_mask: 128}
    - {start_s: 10.0, end_s: 12.0, p_rad_s: 0.0, q_rad_s: 0.0, r_rad_s: 0.0, thrust: 0.5, type_mask: 128}
    - {start_s: 12.0, end_s: 16.0, p_rad_s: 0.1, q_rad_s: -0.05, r_rad_s: 0.1, thrust: 0.5, type_mask: 128}
    - {start_s: 16.0, end_s: 17.0, p_rad_s: 0.0, q_rad_s: 0.0, r_rad_s: 0.0, thrust: 0.5, type_mask: 1}
    - {start_s: 17.0, end_s: 20.0, p_rad_s: -0.2, q_rad_s: 0.1, r_rad_s: -0.1, thrust: 0.5, type_mask: 128}
faults:
  - {kind: bias, sensor: gyro, axes: [roll], value: 1.0, start_s: 12.0, end_s: 13.0}
