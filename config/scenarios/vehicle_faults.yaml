# A vehicle that stops following its commands: sensors healthy, the vehicle itself failing.
# Lockstep friendly. Keys not given take the defaults listed in nominal.yaml.

name: vehicle_faults          # free text, copied into the ground truth
seed: 11                      # seed of every random draw; --seed overrides it
duration_s: 30                # simulated seconds; --duration overrides it

vehicle:                      # the airframe
  autopilot: px4              # MAV_AUTOPILOT_PX4
  rate_time_constant_s: [0.05, 0.05, 0.1]  # rate-loop lag per axis (s)

faults:                       # each active on physics ticks with start_s <= t_s < end_s
  - kind: gain                # the rate loop's gain times factor (time constant tau / factor)
    axes: [roll, pitch]       # any of roll, pitch, yaw
    factor: 0.2               # 0.01..100; 0.2 = five times slower
    start_s: 8.0              # first affected physics tick: t_s >= start_s
    end_s: 12.0               # back to normal at end_s (null = to the end)
  - kind: motor               # one motor's thrust lost: an angular acceleration the rate loop fights
    value: [20.0, -20.0, 5.0] # rad/s^2 per axis (roll, pitch, yaw); the rate settles tau * value off
    start_s: 18.0             # first affected physics tick
    end_s: 22.0               # back to normal at end_s (null = to the end)

offboard:                     # scripted companion: setpoints, arming, mode change
  rate_hz: 50                 # setpoints per second within segments
  arm_s: 0.5                  # arm at this time
  mode_s: 0.8                 # switch to OFFBOARD (the stream runs from 0.2 s)
  mode: OFFBOARD              # PX4's offboard mode
  segments:                   # body-rate setpoints (type_mask 128 = rates + thrust)
    - {start_s: 0.2, end_s: 10.0, p_rad_s: 0.2, q_rad_s: 0.0, r_rad_s: 0.0, thrust: 0.5, type_mask: 128}
    - {start_s: 10.0, end_s: 20.0, p_rad_s: -0.2, q_rad_s: 0.2, r_rad_s: 0.1, thrust: 0.5, type_mask: 128}
    - {start_s: 20.0, end_s: 30.0, p_rad_s: 0.0, q_rad_s: -0.2, r_rad_s: 0.0, thrust: 0.5, type_mask: 128}
