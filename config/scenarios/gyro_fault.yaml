# Gyro fault: nominal noise, then from t = 10 s the gyro noise grows five-fold on all axes
# (the paper's Fig. 15 setting: detect the extra noise). A scripted companion flies a slow
# roll/pitch pattern so that a lockstep run needs no link. Keys not given take the defaults
# listed in nominal.yaml.

name: gyro_fault              # free text, copied into the ground truth
seed: 1                       # seed of every random draw; --seed overrides it
duration_s: 20                # simulated seconds; --duration overrides it

vehicle:                      # the airframe, its controllers and its identity on the link
  autopilot: px4              # px4 or ardupilot
  rate_time_constant_s: [0.05, 0.05, 0.1]  # rate loop time constants (roll, pitch, yaw), s
  offboard_timeout_s: 1.0     # level after this long without setpoints, s

telemetry:                    # stream rates (HEARTBEAT is always 1 Hz)
  attitude_rate_hz: 100       # ATTITUDE per second, 50..250

sensors:                      # nominal white noise on every sample
  gyro_noise_rad_s: 0.005     # nominal gyro noise (std, rad/s)
  attitude_noise_rad: 0.002   # nominal attitude noise (std, rad)

faults:                       # scheduled sensor faults, in any order
  - kind: noise               # multiply the nominal noise
    sensor: gyro              # gyro (body rates) or attitude (Euler angles)
    axes: [roll, pitch, yaw]  # which axes, any of roll, pitch, yaw
    factor: 5.0               # k: noise std becomes k * nominal, 0..10000
    start_s: 10.0             # from this time on (samples with t_s >= start_s)
    end_s: null               # until this time (exclusive); null = to the end

offboard:                     # a scripted offboard companion inside the simulator
  sender_sysid: 255           # system id its setpoints are recorded with, 1..255
  sender_compid: 190          # component id, 0..255
  rate_hz: 50                 # setpoints per second while a segment is active, 0.1..1000
  arm_s: 0.5                  # arm at this time (null = never)
  mode_s: 0.6                 # switch to `mode` at this time (null = never)
  mode: OFFBOARD              # OFFBOARD (px4) or GUIDED (ardupilot); the default
  disarm_s: null              # disarm at this time (null = never)
  segments:                   # SET_ATTITUDE_TARGET at rate_hz for start_s <= t < end_s
    - {start_s: 0.2, end_s: 5.0, p_rad_s: 0.1, q_rad_s: 0.0, r_rad_s: 0.0, thrust: 0.5, type_mask: 128}
    - {start_s: 5.0, end_s: 10.0, p_rad_s: -0.1, q_rad_s: 0.05, r_rad_s: 0.0, thrust: 0.5, type_mask: 128}
    - {start_s: 10.0, end_s: 15.0, p_rad_s: 0.1, q_rad_s: -0.05, r_rad_s: 0.1, thrust: 0.5, type_mask: 128}
    - {start_s: 15.0, end_s: 20.0, p_rad_s: -0.1, q_rad_s: 0.0, r_rad_s: -0.1, thrust: 0.5, type_mask: 128}
    # p/q/r_rad_s: body rates; thrust: collective, 0..1; type_mask: SET_ATTITUDE_TARGET bits
    # (1/2/4 ignore roll/pitch/yaw rate, 32 thrust_body, 64 ignore throttle, 128 ignore
    # attitude); with bit 128 clear, roll_rad/pitch_rad/yaw_rad give the attitude setpoint
