# mavguard daemon configuration: every key with its default and what it does.
# Load with `mavguard run ... --config config/daemon.yaml`; any key may be left out (its default
# applies); an unknown key or a value out of range is refused at start-up with the key's name.
# Angles are rad, rates rad/s, times s; rewards and margins are the envelope's normalized units.

filter:                           # Setpoint filter (Section V.A, Theorem 2, Algorithm 2).
  mode: minimax                   # minimax: closest safe candidate; paper: Algorithm 2 literally (minimax | paper)
  candidates: 64                  # D: perturbed candidates around a request (1 .. 4096)
  line_candidates: 8              # candidates on the segment from the request to zero rates (minimax) (0 .. 256)
  sigma_alpha: 0.1                # spread of the candidate perturbations (rad/s, Euler rates) (0.0 .. 10.0)
  state_perturbations: 6          # M: perturbations of the measured attitude per candidate (worst case) (0 .. 1024)
  sigma_state: 0.02               # spread of the attitude perturbations (rad) (0.0 .. 1.0)
  path_points: 24                 # critic checks on the segment zero rates -> request, less one; 0 = Theorem 2 at the request only (0 .. 256)
  margin_lipschitz: null          # how fast the margin may change per rad/s of Euler rate, for the path check between its points; null = estimated from the model's critic (0.0 .. 1e6)
  max_path_checks: 16             # perturbed candidates whose own path is checked per decision, at most (bounds the decision time) (0 .. 4096)
  error_bound: null               # critic error bound of Theorem 2 (reward units); null = from the model file's error statistics by error_bound_rule (0.0 .. 10.0)
  error_bound_rule: auto          # bound a request must clear to pass unchanged. auto: the model file's certification bound (held-out error near the boundary) if it has one, else k_sigma; k_sigma: mean_err + error_bound_k * sigma_err (paper Sec. V.A's own alternative); max: r_err_max (Theorem 2 literally). A replacement clears the maximum error: near the boundary under auto with that field, else r_err_max (auto | k_sigma | max)
  error_bound_k: 4.0              # k of the k_sigma rule (never more than r_err_max) (0.0 .. 100.0)
  fallback: level                 # nothing safe: level = level attitude at the current heading with zero rates; hold = zero body rates; drop = send nothing (level | hold | drop)
  unchecked: fallback             # a setpoint that cannot be checked (stale, NaN, outside the box, sender, mismatch, signing): send the fallback (level if filter.fallback is drop) or nothing (fallback | drop)
  max_attitude_age_s: 0.2         # older attitude is stale: no setpoint is checked against it (0.0 .. 10.0)
  attitude_setpoints: forward     # SET_ATTITUDE_TARGET without body rates (quaternion only): forward and count, or block (forward | block)
  allow_senders: []               # e.g. ['255:190', '1:191']; SYSID:COMPID of the offboard senders allowed to send setpoints ('*' matches any); empty = anyone
  fallback_thrust: 0.5            # thrust of a fallback when the request's is not finite and no checked one was seen (0.0 .. 1.0)
  seed: 0                         # seed of the selector's random perturbations (0 .. 4294967295)
  limits:                         # the envelope's limits the daemon is set for: a model file trained for other limits is refused at start-up; null = check the inputs' and QoIs' names only
    - {qoi: p, kind: max, value: 3.5}
    - {qoi: p, kind: min, value: -3.5}
    - {qoi: phi_dot, kind: max, value: 2.5}
    - {qoi: phi_dot, kind: min, value: -2.5}
    - {qoi: theta_dot, kind: max, value: 2.5}
    - {qoi: theta_dot, kind: min, value: -2.5}
  edge_guard: true                # at the edge of the trained box: replace a request that would carry the attitude out of the box within edge_horizon_s by one that keeps it inside
  edge_time_constant_s: 0.05      # the rate loop's time constant in the edge look-ahead (first order) (0.0 .. 5.0)
  edge_horizon_s: 0.2             # how far the edge look-ahead looks (s); null = the setpoint period (time since the sender's previous setpoint) (0.001 .. 5.0)
  edge_margin_rad: 0.03           # the look-ahead keeps roll and pitch this far inside the box (rad) (0.0 .. 0.5)

detector:                         # Fault detection (Section V.B, eq. 16–17).
  enabled: true                   # run the fault detector (needs a model with a critic)
  calibration_inputs: 300         # N: armed inputs used to recalibrate the cutoff (1 .. 100000)
  k_sigma: 3.0                    # d_e = k * sigma_err (0.0 .. 100.0)
  debounce: 3                     # consecutive exceedances before an alarm (1 .. 1000)
  clear_after: 25                 # consecutive samples below clear_ratio * cutoff that clear the alarm (1 .. 100000)
  clear_ratio: 0.8                # hysteresis: errors must fall below this share of the cutoff to count as clear (0.01 .. 1.0)
  min_cutoff_reward: 0.02         # floor of the critic error's cutoff (reward units): a quiet calibration never makes it hair-trigger (0.0 .. 10.0; was min_cutoff)
  alarm_while_calibrating: false  # alarm against the model file's cutoff before the recalibration is done
  sensor_check: true              # also compare the gyro's Euler rates with the Kalman filter's from the angle sequence (needs no critic)
  sensor_k_sigma: 6.0             # sensor check cutoff: mean + k sigma of the calibration's disagreement (0.0 .. 100.0)
  sensor_min_cutoff_rad_s: 0.3    # floor of the sensor check cutoff (rad/s): filter lag in a quick manoeuvre stays below it (0.0 .. 100.0; was sensor_min_rad_s)
  tracking_time_constant_s: 0.05  # expected rate-loop lag: the command is low-passed with it before the critic sees it (0 = raw) (0.0 .. 5.0)
  stream_timeout_s: 0.5           # a setpoint stream is active while the last checked setpoint is younger than this (0.01 .. 10.0)
  offboard_modes: [393216, 4]     # HEARTBEAT custom_mode values in which the vehicle flies the offboard setpoints (PX4 OFFBOARD = 393216, ArduCopter GUIDED = 4); [] = any mode
  statistic: standardized         # standardized: eq. 16's residual over its expected size at the input and manoeuvre, against z_limit; paper: eq. 16-17 as printed (|r - rbar| against mean + k sigma of the calibration), for Fig. 15 (standardized | paper)
  z_limit: 6.0                    # standardized statistic: the cutoff's floor (in expected sizes) (0.5 .. 1000.0)
  window_check: true              # standardized statistic only: also sum the squared standardized QoI residuals (measured QoIs against q(a), over dq; their consecutive differences by default) of the last window_inputs offboard inputs: sees a rise of the sensors' noise that single inputs do not (Fig. 15)
  window_inputs: 6                # W: judged inputs (differences) the window check sums (its exact cutoff takes 2 s to compute at 12) (1 .. 12)
  window_of: differences          # differences: of consecutive judged inputs' residuals (over sqrt 2): white sensor noise keeps its spread, a slowly varying model error (tracking, filter lag at 100 Hz) cancels; levels: the residuals themselves, which also see a slow error (a weak rate loop) but not only faults in hard flying (differences | levels)
  window_alpha: 1.0e-06           # tail probability of the window check's cutoff with white residuals (per window, no fault; overlapping differences: their exact law, not chi-square) (1e-15 .. 0.1)
  tracking_uncertainty: 1.0       # in a transient the vehicle may be off the lag model by this share of the demand's distance from it (0.0 .. 10.0)
  kf_lag_s: 0.05                  # the Kalman filter's Euler rates trail changing ones by about this: the expected error is this times their rate of change (0.0 .. 1.0)
  critic_error_quantile: 0.995    # the critic's error scale per bin of rbar: this quantile of the held-out errors (0.5 .. 0.99999)
  sensor_statistic: nis           # nis: the gyro carries the measured attitude forward, innovation against its covariance (chi-square); gap: the largest gap between the gyro's and the Kalman filter's Euler rates against a calibrated cutoff (nis | gap)
  gyro_noise_rad_s: 0.005         # standard deviation of the gyro's body rates (rad/s) (1e-06 .. 10.0)
  nis_windows_s: [0.1, 0.4]       # spans over which the gyro carries the attitude forward (s): short reacts fast, long sees small biases (0.005 .. 10.0)
  nis_alpha: 1.0e-07              # chi-square tail probability of the NIS cutoff (per sample and window, no fault) (1e-15 .. 0.1)
  nis_time_resolution_s: 0.0005   # timestamp resolution (half of time_boot_ms' 1 ms) (0.0 .. 0.1)
  tracking_check: true            # also check that the vehicle follows the offboard body rates (gyro one sample ahead of a rate-loop model)
  rate_time_constants_s: [0.05, 0.05, 0.1]  # the vehicle's rate-loop time constant per axis (roll, pitch, yaw), for the tracking check and for how long the window check allows for a command flown briefly (0.001 .. 5.0)
  rate_tau_uncertainty: 0.3       # how well those time constants are known (a share of the lag's step) (0.0 .. 10.0)
  command_latency_s: 0.02         # how late a command may take effect at the vehicle, and a sample reach us, beyond the link's quickest: the tracking check counts every command let through from this long before an interval as possibly in force, and does not judge a sample that came later than this (0.0 .. 1.0)
  tracking_window: 10             # samples whose standardized squares the tracking check sums (chi-square dof) (1 .. 1000)
  tracking_alpha: 1.0e-10         # chi-square tail probability of the tracking check's cutoff (the rate-loop model is rougher than the sensors') (1e-15 .. 0.1)
  gain_check: true                # with the tracking check: also fit the rate loop's gain relative to rate_time_constants_s over gain_window intervals and alarm where it is surely below gain_min (a loop that lost its gain)
  gain_window: 50                 # intervals (ATTITUDE samples) over which the rate loop's gain is fitted (3 .. 1000)
  gain_min: 0.6                   # a rate loop slower than this share of the modelled one is a fault (0.01 .. 1.0)
  gain_alpha: 1.0e-9              # one-sided normal tail probability of the gain check's cutoff (per fit, no fault) (1e-15 .. 0.1)
  frozen_samples: 5               # this many exactly equal readings in a row on one axis: a stuck sensor (0 = off) (0 .. 10000)

estimator:                        # Attitude Kalman filter (Euler rates from the angle sequence).
  angle_noise_rad: 0.003          # standard deviation of the measured angles (rad) (1e-06 .. 1.0)
  accel_psd_rad2_s3: 30.0         # spectral density of the white angular acceleration that drives the rates ((rad/s^2)^2 s = rad^2/s^3) (1e-06 .. 1000000.0; was accel_noise_rad_s2)
  initial_rate_std_rad_s: 2.0     # prior spread of the Euler rates when the filter (re)starts (rad/s) (1e-06 .. 100.0)
  max_gap_s: 0.5                  # a longer gap between ATTITUDE samples restarts the filter (0.001 .. 60.0)
  singular_pitch_rad: 1.4         # beyond this |pitch| the Euler rates are near-singular: nothing is judged from them (0.5 .. 1.57)
  unwrap: true                    # unwrap roll as well as yaw and follow pitch over ±90°; false = yaw only, to replay logs recorded so

rc:                               # The pilot's sticks (RC_CHANNELS) as demanded body rates, like an ACRO rate map.
  enabled: true                   # read RC_CHANNELS and warn before a demanded manoeuvre leaves the envelope
  roll_channel: 1                 # RC channel of the roll stick (1-based) (1 .. 18)
  pitch_channel: 2                # RC channel of the pitch stick (1 .. 18)
  yaw_channel: 4                  # RC channel of the yaw stick (1 .. 18)
  pwm_min_us: 1000                # stick fully low/left (us) (500 .. 2500)
  pwm_mid_us: 1500                # stick centred (us) (500 .. 2500)
  pwm_max_us: 2000                # stick fully high/right (us) (500 .. 2500)
  deadband_us: 10                 # no demand within this many us of the centre (0 .. 500)
  max_rates_rad_s: [3.5, 3.5, 2.0]  # full stick = these body rates (roll, pitch, yaw), rad/s (0.0 .. 30.0)
  expo: 0.0                       # stick expo: demand = (1 - expo) x + expo x^3 (0.0 .. 1.0)
  reverse_pitch: false            # false: high PWM on the pitch channel is nose up (stick back, ArduPilot's default); true: the reverse
  rate_modes: [1, 327680]         # HEARTBEAT custom_mode values that fly the sticks as rates (ArduCopter ACRO = 1, PX4 ACRO = 327680)

alarms:                           # STATUSTEXT alarms.
  min_interval_s: 1.0             # at most one STATUSTEXT of each kind per this many seconds (0.0 .. 3600.0)
  per_kind_interval_s: {fault: 0.5}  # overrides of min_interval_s by kind (fault, replaced, fallback, unchecked, envelope, ...)
  to_vehicle: true                # also send alarms towards the flight controller (its log keeps them)
  envelope_margin: 0.0            # warn when the pilot's demand has an SVM decision below this (-1.0 .. 1.0)
  source: own                     # who alarms come from on the --out links: own = mavguard's component (identity.component_id); autopilot = the vehicle's own (sysid, compid), which MAVProxy shows (the vehicle's messages are then renumbered on those links; README); both = each alarm twice (own | autopilot | both)

identity:                         # Who mavguard is on the link.
  system_id: null                 # system id of mavguard's own messages; null = the vehicle's, learned from its HEARTBEAT (1 .. 255)
  component_id: 191               # component id (MAV_COMP_ID_ONBOARD_COMPUTER = 191) (1 .. 255)
  mav_type: 18                    # HEARTBEAT type (MAV_TYPE_ONBOARD_CONTROLLER = 18) (0 .. 255)
  heartbeat_hz: 1.0               # own HEARTBEAT rate (0 = none) (0.0 .. 50.0)
  setpoint_source: mavguard       # source ids of replaced setpoints: mavguard's own, or the original sender's (mavguard | sender)
  vehicle_types: [2, 3, 4, 13, 14, 15]  # MAV_TYPEs the quadrotor model fits (multirotors); another type is a model mismatch

links:                            # Links and signing.
  baud: 115200                    # serial baud rate when the connection string gives none (DEVICE,BAUD) (1200 .. 12000000)
  reopen_delay_s: 0.5             # first wait before re-opening a link that failed (doubles up to reopen_max_s) (0.01 .. 60.0)
  reopen_max_s: 5.0               # longest wait between re-open attempts (0.01 .. 600.0)
  vehicle_timeout_s: 3.0          # no HEARTBEAT from the vehicle for this long: link lost alarm (0.1 .. 600.0)
  route_between_outs: true        # forward messages from one --out to the other --out links too (a ground station sees the companion)
  setpoint_queue: 8               # of the setpoints one sender has waiting when the daemon reads, the newest this many are decided and the older ones dropped as superseded (counted, logged): a flood cannot queue up (1 .. 4096)
  busy_poll_s: 0.0                # after a message, poll for the next one without sleeping for this long: the CPU and its caches stay warm, which cuts the added latency, and a core stays busy; 0 = off (sleep in select) (0.0 .. 10.0)
  master_key: null                # MAVLink 2 signing key of the flight-controller link: 64 hex digits, or a passphrase (SHA-256 of it, as MAVProxy)
  out_keys: []                    # signing keys of the --out links in order (null = unsigned link)
  allow_unsigned: [RADIO_STATUS]  # message names accepted unsigned on a signed link (never SET_ATTITUDE_TARGET)

log:                              # The decision log.
  decision_log: null              # JSON-lines file of every setpoint decision and alarm; null = none
                                  # (e.g. /var/log/mavguard/decisions.jsonl; --log overrides it)
  counters_interval_s: 5.0        # write the counters to the log this often (0.1 .. 3600.0)
