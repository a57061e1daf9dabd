# Every fault kind once, one after the other, over a 30 s scripted offboard flight (lockstep
# friendly: no link needed). ArduPilot-flavoured, to exercise the other mode numbering.
# Keys not given take the defaults listed in nominal.yaml.

name: all_faults              # free text, copied into the ground truth
seed: 7                       # seed of every random draw; --seed overrides it
duration_s: 30                # simulated seconds; --duration overrides it

vehicle:                      # the airframe, its controllers and its identity on the link
  autopilot: ardupilot        # MAV_AUTOPILOT_ARDUPILOTMEGA; modes STABILIZE=0, ACRO=1, GUIDED=4
  sysid: 1                    # vehicle system id
  compid: 1                   # vehicle component id
  offboard_timeout_s: 3.0     # level after this long without setpoints (ArduPilot GUID_TIMEOUT)

telemetry:                    # stream rates (HEARTBEAT is always 1 Hz)
  attitude_rate_hz: 50        # ATTITUDE per second, 50..250

sensors:                      # nominal white noise on every sample
  gyro_noise_rad_s: 0.005     # nominal gyro noise (std, rad/s)
  attitude_noise_rad: 0.002   # nominal attitude noise (std, rad)

faults:                       # each active on samples with start_s <= t_s < end_s (end_s null = forever)
  - kind: noise               # extra noise: nominal std times factor
    sensor: gyro              # gyro (p, q, r) or attitude (roll, pitch, yaw)
    axes: [roll, pitch, yaw]  # any of roll, pitch, yaw
    factor: 4.0               # k, 0..10000
    start_s: 3.0              # first affected sample: t_s >= start_s
    end_s: 6.0                # samples with t_s >= end_s are clean again (null = to the end)
  - kind: bias                # constant offset added to the reading
    sensor: gyro              # gyro (p, q, r) or attitude (roll, pitch, yaw)
    axes: [roll]              # any of roll, pitch, yaw
    value: [0.2, 0.0, 0.0]    # offset per axis (roll, pitch, yaw), rad/s for gyro, rad for
                              # attitude; a single number applies to every listed axis
    start_s: 7.0              # first affected sample: t_s >= start_s
    end_s: 10.0               # samples with t_s >= end_s are clean again (null = to the end)
  - kind: drift               # offset growing linearly from 0 at start_s
    sensor: attitude          # gyro (p, q, r) or attitude (roll, pitch, yaw)
    axes: [pitch]             # any of roll, pitch, yaw
    rate: [0.0, 0.02, 0.0]    # growth per second per axis (rad/s per s for gyro, rad per s)
    start_s: 11.0             # first affected sample: t_s >= start_s
    end_s: 14.0               # samples with t_s >= end_s are clean again (null = to the end)
  - kind: stuck               # the reading freezes
    sensor: gyro              # gyro (p, q, r) or attitude (roll, pitch, yaw)
    axes: [pitch, yaw]        # any of roll, pitch, yaw
    value: null               # null = hold the last value reported before start_s, or a
                              # number / [roll, pitch, yaw] to stick at
    start_s: 15.0             # first affected sample: t_s >= start_s
    end_s: 18.0               # samples with t_s >= end_s are clean again (null = to the end)
  - kind: dropout             # no ATTITUDE at all (HEARTBEAT and the rest continue)
    start_s: 19.0             # first affected sample: t_s >= start_s
    end_s: 21.0               # samples with t_s >= end_s are clean again (null = to the end)
  - kind: spoof               # another system sends ATTITUDE (and HEARTBEAT) as if a vehicle
    sysid: 42                 # its system id, 1..255 (not the vehicle's sysid/compid pair)
    compid: 1                 # its component id, 0..255
    rate_hz: 20               # spoofed ATTITUDE per second, 0.1..250
    heartbeat: true           # also send a HEARTBEAT at 1 Hz, same autopilot/mode as the vehicle
    values: {roll_rad: 0.3, pitch_rad: -0.2, yaw_rad: 0.0, p_rad_s: 0.0, q_rad_s: 0.0, r_rad_s: 0.0}  # the spoofed ATTITUDE fields (rad, rad/s; omitted = 0)
    start_s: 22.0             # first affected sample: t_s >= start_s
    end_s: 25.0               # samples with t_s >= end_s are clean again (null = to the end)
  - kind: gain                # the vehicle's rate loop weakens: its gain times factor (tau / factor)
    axes: [roll]              # any of roll, pitch, yaw
    factor: 0.3               # 0.01..100
    start_s: 25.5             # first affected physics tick: t_s >= start_s
    end_s: 26.5               # back to normal at end_s (null = to the end)
  - kind: motor               # a motor's thrust lost: an angular acceleration the rate loop fights
    value: [15.0, 15.0, 0.0]  # rad/s^2 per axis (roll, pitch, yaw)
    start_s: 27.0             # first affected physics tick: t_s >= start_s
    end_s: 28.0               # back to normal at end_s (null = to the end)

pilot:                        # scripted RC sticks (sent as RC_CHANNELS; flies STABILIZE/ACRO only)
  interpolation: linear       # step or linear
  keyframes:                  # stick keyframes, increasing t_s (roll/pitch/yaw in [-1, 1], throttle [0, 1])
    - {t_s: 0.0, roll: 0.0, pitch: 0.0, yaw: 0.0, throttle: 0.5}
    - {t_s: 15.0, roll: 0.3, pitch: -0.2, yaw: 0.1, throttle: 0.6}
    - {t_s: 30.0, roll: 0.0, pitch: 0.0, yaw: 0.0, throttle: 0.5}

offboard:                     # scripted companion: setpoints, arming, mode change
  sender_sysid: 255           # recorded sender of its setpoints
  sender_compid: 190          # recorded sender component id
  rate_hz: 25                 # setpoints per second within segments
  arm_s: 0.5                  # arm at this time
  mode_s: 0.5                 # switch to GUIDED at this time (ArduPilot does not need a stream first)
  mode: GUIDED                # GUIDED is ArduPilot's offboard mode
  disarm_s: 29.0              # disarm near the end
  segments:                   # body-rate setpoints (type_mask 128 = rates + thrust)
    - {start_s: 1.0, end_s: 12.0, p_rad_s: 0.05, q_rad_s: -0.05, r_rad_s: 0.1, thrust: 0.5, type_mask: 128}
    - {start_s: 12.0, end_s: 26.0, p_rad_s: -0.05, q_rad_s: 0.05, r_rad_s: -0.1, thrust: 0.5, type_mask: 128}
    # from 26 s no setpoints: after offboard_timeout_s (3 s) the vehicle levels
