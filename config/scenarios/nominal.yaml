# Nominal flight: sensor noise only, no faults. A PX4-flavoured quadrotor that a ground station
# or an offboard program drives over the link (arm, switch to OFFBOARD, stream body rates).
# Every key is optional; the values shown are the defaults unless a comment says otherwise.

name: nominal                 # free text, copied into the ground truth's "start" record
seed: 0                       # seed of every random draw; mavguard-sim --seed overrides it
duration_s: null              # stop after this many simulated seconds; null = until SIGINT/SIGTERM
truth: null                   # ground-truth JSON-lines path (relative to the working directory);
                              # null = none; --truth overrides it

vehicle:                      # the airframe, its controllers and its identity on the link
  autopilot: px4              # px4 (MAV_AUTOPILOT_PX4, OFFBOARD/STABILIZED/ACRO/MANUAL) or
                              # ardupilot (MAV_AUTOPILOT_ARDUPILOTMEGA, GUIDED/STABILIZE/ACRO)
  sysid: 1                    # MAVLink system id of the vehicle, 1..255
  compid: 1                   # MAVLink component id (1 = autopilot), 1..255
  physics_rate_hz: 1000       # physics ticks per second, 100..5000; every message is sent on a tick
  rate_time_constant_s: [0.05, 0.05, 0.1]  # first-order rate loop time constant per axis
                              # (roll, pitch, yaw), 0.001..5 s; a single number sets all three
  rate_limit_rad_s: null      # clip every rate command to +-this (0.1..100); null = no limit,
                              # like PX4/ArduPilot with offboard body-rate setpoints
  attitude_gain_1_s: 4.0      # proportional gain of the attitude controller (levelling,
                              # STABILIZED, attitude setpoints), 0.1..50 1/s
  attitude_rate_limit_rad_s: 2.0  # limit of the Euler rates the attitude controller asks, 0.1..20
  max_tilt_rad: 0.6           # STABILIZED: full roll/pitch stick = this angle, 0.05..1.5
  acro_rate_rad_s: [3.5, 3.5, 2.0]  # ACRO: full stick = these body rates (roll, pitch, yaw), 0.1..30
  stabilized_yaw_rate_rad_s: 2.0    # STABILIZED: full yaw stick = this yaw rate, 0.1..10
  offboard_timeout_s: 1.0     # OFFBOARD/GUIDED: level the vehicle when no setpoint has been
                              # accepted for this long, 0.05..30 (PX4 COM_OF_LOSS_T)
  initial_mode: STABILIZED    # mode at start; default: STABILIZED (px4) or STABILIZE (ardupilot)
  initial_attitude_rad: [0.0, 0.0, 0.0]  # roll, pitch, yaw at start, each in [-pi, pi]
  battery_v: 16.0             # battery voltage reported in SYS_STATUS, 0..60 V

telemetry:                    # stream rates (HEARTBEAT is always 1 Hz)
  attitude_rate_hz: 100       # ATTITUDE messages per second, 50..250
  attitude_target_rate_hz: 25 # ATTITUDE_TARGET per second, 0 (off)..250
  rc_channels_rate_hz: 10     # RC_CHANNELS per second, 0 (off)..250
  sys_status_rate_hz: 1       # SYS_STATUS per second, 0 (off)..50

sensors:                      # nominal white noise on every sample
  gyro_noise_rad_s: 0.005     # standard deviation of white noise on each body rate, 0..10
  attitude_noise_rad: 0.002   # standard deviation of white noise on each Euler angle, 0..10

faults: []                    # none in the nominal flight; see all_faults.yaml

pilot:                        # the scripted RC pilot, sent as RC_CHANNELS (AETR, 1000-2000 us)
  interpolation: step         # step (hold each keyframe) or linear (ramp between keyframes)
  keyframes:                  # in increasing t_s; sticks centred, throttle 0 before the first
    - {t_s: 0.0, roll: 0.0, pitch: 0.0, yaw: 0.0, throttle: 0.5}  # roll/pitch/yaw in [-1, 1],
                              # throttle in [0, 1]; they fly the vehicle in STABILIZED and ACRO

offboard: null                # no scripted companion: the link drives the vehicle
