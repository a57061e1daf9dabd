"""The Monitor: decoded MAVLink messages and a timestamp in, decisions and alarms out.

Shared by ``mavguard run`` and ``mavguard replay``; pure (no sockets, no clock, no pymavlink):
messages are anything with ``get_type()`` and attributes (pymavlink's) or dicts with
``mavpackettype``, ``src_system``, ``src_component`` and the fields. Raw MAVLink units end here.

- ATTITUDE (the vehicle's) → angles, gyro body rates, Euler rates by the inverse kinematics and
  by the Kalman filter, the QoIs ``[p, phi_dot, theta_dot]``, margin and reward; feeds the fault
  detector (eq. 16–17) while armed.
- RC_CHANNELS → the pilot's demanded rates; in a rate mode, a warning before they leave the envelope.
- HEARTBEAT → the vehicle's ids, armed state, mode, type (a non-multirotor is a model mismatch).
- SET_ATTITUDE_TARGET from the offboard side → one ``Decision``: forward (certified), replace
  (the selector's choice), fallback or drop. A setpoint that cannot be checked is never forwarded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .config import DaemonConfig
from .detector import DetectorSettings, FaultDetector, model_cutoff
from .errors import ModelFileError, SingularAttitudeError
from .estimator import AttitudeEstimator, EstimatorSettings
from .kinematics import body_to_euler_rates, euler_rates_to_body
from .selector import Selector, SelectorSettings
from .statustext import RateLimiter, severity_of

#: The input layout and QoIs the daemon computes; a model of another layout cannot be used.
INPUTS = ("phi", "theta", "psi", "phi_dot", "theta_dot", "psi_dot")
QOIS = ("p", "phi_dot", "theta_dot")

MAV_AUTOPILOT_INVALID = 8
MAV_MODE_FLAG_SAFETY_ARMED = 128
IGNORE_RATES = 1 | 2 | 4
USE_THRUST_BODY, IGNORE_THROTTLE, IGNORE_ATTITUDE = 32, 64, 128
SETPOINT_FIELDS = ("time_boot_ms", "target_system", "target_component", "type_mask", "q",
                   "body_roll_rate", "body_pitch_rate", "body_yaw_rate", "thrust", "thrust_body")
COUNTERS = ("setpoints", "forwarded", "replaced", "fallback", "dropped", "unchecked", "attitude_setpoints",
            "alarms", "alarms_held", "telemetry", "foreign_attitude", "bad_attitude", "bad_packets",
            "signing_rejected")


@dataclass(frozen=True)
class Decision:
    """What to do with one offboard setpoint. ``setpoint`` holds the fields to send for
    ``replace`` and ``fallback``; ``forward`` sends the original message unchanged."""

    action: str
    reason: str
    t_s: float
    setpoint: dict | None = None
    info: dict = field(default_factory=dict)

    def record(self) -> dict:
        out = {"event": "decision", "t_s": round(self.t_s, 6), "action": self.action, "reason": self.reason}
        out.update(self.info)
        if self.setpoint is not None:
            out["sent"] = {k: self.setpoint[k] for k in ("body_roll_rate", "body_pitch_rate", "body_yaw_rate", "type_mask")}
        return out


@dataclass(frozen=True)
class Alarm:
    """An event for the operator. ``send`` is False when disarmed or held back by the rate limit
    (it is still logged); ``held_back`` counts earlier alarms of this kind that were not sent."""

    kind: str
    severity: int
    text: str
    t_s: float
    send: bool
    held_back: int = 0
    info: dict = field(default_factory=dict)

    def record(self) -> dict:
        out = {"event": "alarm", "t_s": round(self.t_s, 6), "kind": self.kind, "severity": self.severity,
               "text": self.text, "sent": self.send}
        out.update(self.info)
        return out


@dataclass(frozen=True)
class VehicleState:
    """The latest ATTITUDE sample, decoded and evaluated."""

    t_s: float
    vehicle_t_s: float
    angles: np.ndarray
    body_rates: np.ndarray
    euler_rates_gyro: np.ndarray
    euler_rates_kf: np.ndarray
    qois: np.ndarray
    margin: float
    reward: float
    in_box: bool
    armed: bool
    fault_err: float = math.nan
    fault_cutoff: float = math.nan


def _type(msg) -> str:
    return msg["mavpackettype"] if isinstance(msg, dict) else msg.get_type()


def _src(msg) -> tuple[int, int]:
    if isinstance(msg, dict):
        return int(msg.get("src_system", 0)), int(msg.get("src_component", 0))
    return msg.get_srcSystem(), msg.get_srcComponent()


def _get(msg, name, default=None):
    if isinstance(msg, dict):
        return msg.get(name, default)
    return getattr(msg, name, default)


def _finite(values) -> bool:
    try:
        return all(math.isfinite(v) for v in values)
    except TypeError:  # not a number
        return False


def _rounded(value, digits):
    """``value`` rounded for the decision log, ``None`` if it is not a finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return round(v, digits) if math.isfinite(v) else None


def _allowed(patterns: list[str], sender: tuple[int, int]) -> bool:
    if not patterns:
        return True
    for pat in patterns:
        s, _, c = pat.partition(":")
        if (s == "*" or s == str(sender[0])) and (c in ("*", "") or c == str(sender[1])):
            return True
    return False


def error_bound_of(stats: dict, rule: str = "k_sigma", k: float = 4.0) -> float | None:
    """The critic error bound of Theorem 2 from a model file's error statistics, or ``None``.

    ``max`` is Theorem 2 literally: ``r_err_max``. But a maximum over finitely many runs is an
    extreme-value statistic: it measures the tail of one sample (the test fixture's critic has
    sigma_err 0.024 and r_err_max 0.26) and made the filter replace half of the truly safe
    requests. The paper's Section V.A closes with the remedy we take as the default, ``k_sigma``:
    ``mean_err + k * sigma_err`` (never more than ``r_err_max``). ``mean_weighted_err`` stands in
    for ``mean_err`` in files that lack it.
    """
    r_max = stats.get("r_err_max")
    if rule == "max":
        return None if r_max is None else float(r_max)
    mean = stats.get("mean_err", stats.get("mean_weighted_err"))
    sigma = stats.get("sigma_err")
    if mean is None or sigma is None:
        return None if r_max is None else float(r_max)
    bound = float(mean) + k * float(sigma)
    return bound if r_max is None else min(bound, float(r_max))


class Monitor:
    """``on_message(msg, t_s, origin)`` with ``origin`` ``"vehicle"`` or ``"offboard"``; ``tick(t_s)``."""

    def __init__(self, model, config: DaemonConfig = DaemonConfig()):
        if tuple(model.box.names) != INPUTS or tuple(model.envelope.qois) != QOIS:
            raise ModelFileError(model.meta.get("path", "model"),
                                 f"inputs {list(model.box.names)} / QoIs {list(model.envelope.qois)} do not match the daemon's "
                                 f"{list(INPUTS)} / {list(QOIS)}: train a quadrotor model (mavguard-train fit --problem quadrotor)")
        self.model = model
        self.config = config
        self.defer = False
        """Leave an ATTITUDE sample's rest to `flush` (the daemon's choice; replay and tests flush at once)."""
        self._pending = None
        f, d = config.filter, config.detector
        self.notes: list[str] = []
        bound = f.error_bound if f.error_bound is not None else error_bound_of(model.error_stats, f.error_bound_rule, f.error_bound_k)
        if bound is None:
            bound = 0.0
            self.notes.append("the model has no critic error statistics and filter.error_bound is not set: Theorem 2 bound is 0")
        if model.critic is None:
            self.notes.append("the model has no critic: setpoints are checked by the SVM alone; fault detection is off")
        self.error_bound = float(bound)
        # a replacement clears Theorem 2's own bound (SelectorSettings.candidate_bound says why)
        strict = f.error_bound if f.error_bound is not None else error_bound_of(model.error_stats, "max")
        self.candidate_bound = self.error_bound if strict is None else max(float(strict), self.error_bound)
        self.selector = Selector(model, SelectorSettings(
            mode=f.mode, candidates=f.candidates, line_candidates=f.line_candidates, sigma_alpha=f.sigma_alpha,
            state_perturbations=f.state_perturbations, sigma_state=f.sigma_state, seed=f.seed, path_points=f.path_points, margin_lipschitz=f.margin_lipschitz,
            error_bound=self.error_bound, candidate_bound=self.candidate_bound, max_path_checks=f.max_path_checks))
        self.certifiable_share = self._certifiable_share()
        if self.certifiable_share is not None and self.certifiable_share < 0.05:
            source = model.error_stats.get("source", "training")
            self.notes.append(f"the critic's error bound {self.error_bound:.3f} (from the model's {source} errors) leaves "
                              f"{self.certifiable_share:.1%} of the trained box certifiable: most setpoints will be replaced "
                              f"or get the fallback; a model trained on more runs has a tighter bound")
        self.rng = np.random.default_rng(f.seed)
        self.estimator = AttitudeEstimator(EstimatorSettings(config.estimator.angle_noise_rad,
                                                             config.estimator.accel_noise_rad_s2,
                                                             max_gap_s=config.estimator.max_gap_s))
        self.detector = None
        if d.enabled and model.critic is not None:
            try:
                initial = model_cutoff(model.error_stats, d.k_sigma)
            except ValueError:
                initial = 1.0
                self.notes.append("the model has no error statistics: the detector starts from a cutoff of 1.0")
            self.detector = FaultDetector(initial, DetectorSettings(d.calibration_inputs, d.k_sigma, d.debounce, d.clear_after,
                                                                    d.clear_ratio, d.alarm_while_calibrating, d.min_cutoff))
        # Not in the paper: the two independent Euler-rate measurements (the gyro through the
        # kinematics, the Kalman filter on the angle sequence) must agree. A sensor fault breaks
        # that whatever the critic's quality; eq. 16-17 needs a critic good where the vehicle flies.
        self.sensor_check = None
        if d.enabled and d.sensor_check:
            self.sensor_check = FaultDetector(d.sensor_min_rad_s, DetectorSettings(
                d.calibration_inputs, d.sensor_k_sigma, d.debounce, d.clear_after, d.clear_ratio, False, d.sensor_min_rad_s))
        self.limiter = RateLimiter(config.alarms.min_interval_s, config.alarms.per_kind_interval_s)
        self.counters = {k: 0 for k in COUNTERS}
        self.vehicle: tuple[int, int] | None = None
        self.vehicle_type: int | None = None
        self.autopilot: int | None = None
        self.armed = False
        self.custom_mode: int | None = None
        self.mismatch: str | None = None
        self.state: VehicleState | None = None
        self._last_vehicle_ms: int | None = None
        self._last_heartbeat_t: float | None = None
        self._link_lost = False
        self._stale = False
        self._cmd_t = -math.inf
        self._cmd = np.zeros(3)       # body rates of the latest checked command
        self._cmd_filtered = np.zeros(3)
        self._rc_rates: np.ndarray | None = None
        self._rc_warned = False
        self._last_thrust: float | None = None
        self._outside_n = 0
        self._outside = False

    @property
    def pilot_rates(self) -> np.ndarray | None:
        """The pilot's demanded body rates from the last RC_CHANNELS (rad/s), if any."""
        return None if self._rc_rates is None else self._rc_rates.copy()

    # ------------------------------------------------------------------ entry points
    def _certifiable_share(self, n: int = 2000) -> float | None:
        """Share of uniform inputs in the trained box that the SVM calls valid and the critic
        vouches for (Theorem 2 at the point): how much the filter can let through unchanged."""
        if self.model.critic is None:
            return None
        a = self.model.box.uniform(n, np.random.default_rng(0))
        ok = (self.model.decision_function(a) >= 0) & (np.abs(self.model.critic_reward(a)) >= self.error_bound)
        return float(ok.mean())

    def on_message(self, msg, t_s: float, origin: str = "vehicle") -> list:
        kind = _type(msg)
        if origin == "offboard":
            if kind == "SET_ATTITUDE_TARGET":
                return self._on_setpoint(msg, t_s)
            return []
        self.counters["telemetry"] += 1
        if kind == "ATTITUDE":
            return self._on_attitude(msg, t_s)
        if kind == "HEARTBEAT":
            return self._on_heartbeat(msg, t_s)
        if kind == "RC_CHANNELS":
            return self._on_rc(msg, t_s)
        return []

    def tick(self, t_s: float) -> list:
        """Time-driven checks: vehicle link liveness and stale telemetry while armed."""
        out = []
        if self._last_heartbeat_t is not None and not self._link_lost:
            if t_s - self._last_heartbeat_t > self.config.links.vehicle_timeout_s:
                self._link_lost = True
                out.append(self._alarm("link", "MG vehicle link lost", t_s))
        if self.armed and self.state is not None and not self._stale:
            if t_s - self.state.t_s > self.config.filter.max_attitude_age_s:
                self._stale = True
                out.append(self._alarm("stale", f"MG attitude stale >{self.config.filter.max_attitude_age_s:g}s", t_s))
        return out

    def count(self, name: str, n: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    def rejected(self, reason: str, t_s: float, sender=None) -> list:
        """A setpoint the link layer refused (bad signature): counted as dropped, one alarm."""
        self.counters["setpoints"] += 1
        self.counters["dropped"] += 1
        self.counters["signing_rejected"] += 1
        info = {"sender": None if sender is None else f"{sender[0]}:{sender[1]}"}
        return [Decision("drop", reason, t_s, None, info), self._alarm("signing", f"MG {reason} setpoint refused", t_s, info)]

    # ------------------------------------------------------------------ telemetry
    def _on_heartbeat(self, msg, t_s):
        autopilot = int(_get(msg, "autopilot", MAV_AUTOPILOT_INVALID))
        src = _src(msg)
        if self.vehicle is None:
            if autopilot == MAV_AUTOPILOT_INVALID:
                return []
            self.vehicle = src
        if src != self.vehicle:
            return []
        out = []
        self._last_heartbeat_t = t_s
        if self._link_lost:
            self._link_lost = False
            out.append(self._alarm("link", "MG vehicle link back", t_s))
        self.autopilot = autopilot
        self.vehicle_type = int(_get(msg, "type", 0))
        self.custom_mode = int(_get(msg, "custom_mode", 0))
        armed = bool(int(_get(msg, "base_mode", 0)) & MAV_MODE_FLAG_SAFETY_ARMED)
        if armed and not self.armed:
            self._stale = False
        self.armed = armed
        if self.vehicle_type not in self.config.identity.vehicle_types and self.mismatch is None:
            self.mismatch = f"vehicle MAV_TYPE {self.vehicle_type} is not one the model fits"
            out.append(self._alarm("mismatch", f"MG model mismatch: MAV_TYPE {self.vehicle_type}", t_s, force=True))
        return out

    def _on_attitude(self, msg, t_s):
        """The part of an ATTITUDE sample the setpoint filter needs (angles, age, box) at once; the
        rest (Kalman filter, QoIs, eq. 16-17, sensor check) by `flush`, at once unless ``defer``."""
        src = _src(msg)
        if self.vehicle is None or src != self.vehicle:
            self.counters["foreign_attitude"] += 1
            if self.vehicle is not None:
                return [self._alarm("foreign", f"MG ATTITUDE from {src[0]}:{src[1]} ignored", t_s)]
            return []
        out = self.flush()  # the previous sample's rest first: the estimator sees every sample in order
        angles = np.array([_get(msg, "roll"), _get(msg, "pitch"), _get(msg, "yaw")], float)
        body = np.array([_get(msg, "rollspeed"), _get(msg, "pitchspeed"), _get(msg, "yawspeed")], float)
        if not (_finite(angles) and _finite(body)):
            self.counters["bad_attitude"] += 1
            self.state = None  # nothing can be checked against it
            return out
        vehicle_ms = int(_get(msg, "time_boot_ms", 0) or 0)
        # from the integer milliseconds: a fixed telemetry rate gives one dt, not a spread of float round-offs
        dt = None if self._last_vehicle_ms is None else (vehicle_ms - self._last_vehicle_ms) / 1000.0
        self._last_vehicle_ms = vehicle_ms
        box = self.model.box
        in_box = bool(np.all((angles >= box.lo[:3]) & (angles <= box.hi[:3])))
        self._stale = False
        if dt is not None and dt > 0:
            tau = self.config.detector.tracking_time_constant_s
            gain = 1.0 if tau <= 0 else 1.0 - math.exp(-dt / tau)
            self._cmd_filtered = self._cmd_filtered + gain * (self._demand(t_s) - self._cmd_filtered)
        commanded = t_s - self._cmd_t < self.config.detector.stream_timeout_s or (
            self._rc_rates is not None and self._in_rate_mode())
        nan3 = np.full(3, math.nan)
        self.state = VehicleState(t_s, vehicle_ms / 1000.0, angles, body, nan3, nan3, nan3, math.nan, math.nan,
                                  in_box, self.armed)
        # what the rest needs, as it was when the sample came (a setpoint may be decided in between)
        self._pending = (self.state, dt, commanded, self._cmd_filtered)
        if not self.defer:
            out += self.flush()
        return out

    def flush(self) -> list:
        """The deferred rest of the latest ATTITUDE sample, if any: Kalman filter, QoIs, margin,
        eq. 16-17, the sensor check, the envelope excursion warning, and the selector's state half.
        The daemon calls it when no message is waiting, so a setpoint that arrives with the sample
        is decided first; its outcome is the same as without deferring."""
        if self._pending is None:
            return []
        state, dt, commanded, cmd_filtered = self._pending
        self._pending = None
        angles, body, t_s = state.angles, state.body_rates, state.t_s
        _, euler_kf = self.estimator.step(angles, dt)
        try:
            euler_gyro = np.array(body_to_euler_rates(angles[0], angles[1], *body), float)
        except SingularAttitudeError:
            euler_gyro = np.full(3, np.nan)
        qois = np.array([body[0], euler_kf[0], euler_kf[1]])
        margin = float(self.model.envelope.f_hat(qois[None])[0])
        out = []
        err, cutoff = math.nan, math.nan
        if self.detector is not None and state.armed and state.in_box:
            err, cutoff, event = self._detect(angles, euler_kf, margin, commanded, cmd_filtered)
            if event == "raised":
                out.append(self._alarm("fault", f"MG FAULT critic err {err:.3f}>{cutoff:.3f}", t_s,
                                       info={"err": round(err, 5), "cutoff": round(cutoff, 5)}))
            elif event == "cleared":
                out.append(self._alarm("fault_cleared", "MG fault cleared", t_s, info={"cutoff": round(cutoff, 5)}))
        if self.sensor_check is not None and state.armed and dt is not None and np.all(np.isfinite(euler_gyro)):
            diff = np.abs(euler_gyro - euler_kf)
            gap = float(diff.max())
            event = self.sensor_check.update(gap)
            if event == "raised":
                axis = "rpy"[int(np.argmax(diff))]
                out.append(self._alarm("sensor", f"MG FAULT gyro/attitude disagree {axis} {gap:.2f}", t_s,
                                       info={"gap_rad_s": round(gap, 4), "cutoff": round(self.sensor_check.cutoff, 4)}))
            elif event == "cleared":
                out.append(self._alarm("sensor_cleared", "MG gyro/attitude agree again", t_s))
        done = replace(state, euler_rates_gyro=euler_gyro, euler_rates_kf=euler_kf, qois=qois, margin=margin,
                       reward=-abs(margin), fault_err=err, fault_cutoff=cutoff)
        if self.state is state:
            self.state = done
            if state.in_box:
                self.selector.prepare(angles)
        out += self._check_outside(margin, qois, t_s)
        return out

    def _check_outside(self, margin, qois, t_s):
        """The measured state outside the envelope for 5 samples in a row: one WARNING per excursion."""
        if not self.armed or not math.isfinite(margin):
            return []
        if margin < 0.0:
            self._outside_n += 1
            if self._outside_n >= 5 and not self._outside:
                self._outside = True
                return [self._alarm("outside", f"MG outside envelope p {qois[0]:.1f} rad/s", t_s,
                                    info={"margin": round(margin, 4), "qois": [round(float(v), 4) for v in qois]})]
        else:
            self._outside_n = 0
            if margin > 0.05:
                self._outside = False
        return []

    def _demand(self, t_s) -> np.ndarray:
        """Body rates the vehicle should be following: the checked command, else the RC demand, else nothing."""
        if t_s - self._cmd_t < self.config.detector.stream_timeout_s:
            return self._cmd
        if self._rc_rates is not None and self._in_rate_mode():
            return self._rc_rates
        return np.zeros(3)

    def _detect(self, angles, euler_kf, margin, commanded, cmd_filtered):
        """eq. 16: |r_observed - rbar(a)| against the cutoff, ``a`` as DESIGN.md's fault detection says."""
        if commanded:
            try:
                rates = np.array(body_to_euler_rates(angles[0], angles[1], *cmd_filtered), float)
            except SingularAttitudeError:
                return math.nan, math.nan, None
        else:
            rates = euler_kf
        a = np.concatenate([angles, rates])
        if not self.model.box.contains(a)[0]:
            return math.nan, self.detector.cutoff, None
        rbar = float(self.model.critic_reward(a[None])[0])
        err = abs(-abs(margin) - rbar)
        event = self.detector.update(err)
        return err, self.detector.cutoff, event

    def _in_rate_mode(self) -> bool:
        return self.custom_mode is not None and self.custom_mode in self.config.rc.rate_modes

    def _on_rc(self, msg, t_s):
        rc = self.config.rc
        if not rc.enabled:
            return []
        src = _src(msg)
        if self.vehicle is not None and src != self.vehicle:
            return []
        sticks = []
        for ch in (rc.roll_channel, rc.pitch_channel, rc.yaw_channel):
            pwm = _get(msg, f"chan{ch}_raw")
            if pwm is None or pwm in (0, 65535):
                self._rc_rates = None
                return []
            delta = float(pwm) - rc.pwm_mid_us
            if abs(delta) <= rc.deadband_us:
                x = 0.0
            elif delta > 0:
                x = min(1.0, (delta - rc.deadband_us) / max(1.0, rc.pwm_max_us - rc.pwm_mid_us - rc.deadband_us))
            else:
                x = max(-1.0, (delta + rc.deadband_us) / max(1.0, rc.pwm_mid_us - rc.pwm_min_us - rc.deadband_us))
            sticks.append((1.0 - rc.expo) * x + rc.expo * x ** 3)
        if rc.reverse_pitch:
            sticks[1] = -sticks[1]
        self._rc_rates = np.array(sticks) * np.asarray(rc.max_rates_rad_s, float)
        if not (self.armed and self._in_rate_mode() and self.state is not None and self.state.in_box):
            self._rc_warned = False
            return []
        try:
            euler = body_to_euler_rates(self.state.angles[0], self.state.angles[1], *self._rc_rates)
        except SingularAttitudeError:
            return []
        check = self.selector.check(np.concatenate([self.state.angles, np.asarray(euler, float)]))
        leaves = (not check.certified) or check.decision < self.config.alarms.envelope_margin
        if leaves and not self._rc_warned:
            self._rc_warned = True
            r = self._rc_rates
            return [self._alarm("envelope", f"MG stick demand leaves envelope {r[0]:.1f} {r[1]:.1f} {r[2]:.1f}", t_s,
                                info={"demand_rad_s": [round(float(v), 4) for v in r], "decision": round(check.decision, 4)})]
        if not leaves:
            self._rc_warned = False
        return []

    # ------------------------------------------------------------------ the setpoint filter
    def _on_setpoint(self, msg, t_s):
        self.counters["setpoints"] += 1
        sender = _src(msg)
        fields = {k: _get(msg, k) for k in SETPOINT_FIELDS}
        if fields["thrust_body"] is None:
            fields["thrust_body"] = [0.0, 0.0, 0.0]
        info = {"sender": f"{sender[0]}:{sender[1]}"}
        mask = int(fields["type_mask"] or 0)
        rates = [fields["body_roll_rate"], fields["body_pitch_rate"], fields["body_yaw_rate"]]
        info["request"] = [_rounded(v, 5) for v in rates]
        if not _allowed(self.config.filter.allow_senders, sender):
            return self._unchecked("sender", fields, t_s, info)
        if self.mismatch is not None:
            return self._unchecked("mismatch", fields, t_s, info)
        numbers = [fields["thrust"], *list(fields["q"] or []), *list(fields["thrust_body"]), *rates]
        if not _finite(numbers):
            return self._unchecked("nonfinite", fields, t_s, info)
        if (mask & IGNORE_RATES) == IGNORE_RATES:
            self.counters["attitude_setpoints"] += 1
            if self.config.filter.attitude_setpoints == "block":
                self.counters["dropped"] += 1
                return [Decision("drop", "attitude_blocked", t_s, None, info),
                        self._alarm("blocked", "MG attitude setpoint blocked", t_s, info)]
            self.counters["forwarded"] += 1
            return [Decision("forward", "attitude_only", t_s, None, info)]
        state = self.state
        if state is None:
            return self._unchecked("no_attitude", fields, t_s, info)
        if t_s - state.t_s > self.config.filter.max_attitude_age_s:
            info["attitude_age_s"] = round(t_s - state.t_s, 4)
            return self._unchecked("stale", fields, t_s, info)
        if not state.in_box:
            return self._unchecked("outside_box", fields, t_s, info)
        rates = [0.0 if mask & bit else float(v) for v, bit in zip(rates, (1, 2, 4))]  # an ignored rate is zero
        angles = state.angles.tolist()
        phi, theta = angles[0], angles[1]
        try:
            euler = body_to_euler_rates(phi, theta, *rates)
        except SingularAttitudeError:
            return self._unchecked("outside_box", fields, t_s, info)
        a = np.array([*angles, *euler])
        check = self.selector.check(a)
        info.update(decision=round(check.decision, 5), rbar=None if math.isnan(check.rbar) else round(check.rbar, 5),
                    attitude=[round(v, 4) for v in angles], attitude_age_s=round(t_s - state.t_s, 4))
        if check.certified:
            return self._accept(rates, fields, t_s, info)
        sel = self.selector.select(a, self.rng)
        info["selector"] = sel.kind
        if sel.a is None:
            return self._fallback("no_safe_candidate", fields, t_s, info, alarm="fallback")
        if sel.kind == "request":
            return self._accept(rates, fields, t_s, info)
        new_rates = [float(v) for v in euler_rates_to_body(phi, theta, *sel.a[3:].tolist())]
        out = dict(fields)
        out.update(type_mask=mask & ~IGNORE_RATES, body_roll_rate=new_rates[0], body_pitch_rate=new_rates[1],
                   body_yaw_rate=new_rates[2])
        info["change_rad_s"] = round(math.dist(new_rates, rates), 5)
        self.counters["replaced"] += 1
        self._remember(new_rates, fields, t_s)
        text = f"MG setpoint replaced {rates[0]:.1f},{rates[1]:.1f},{rates[2]:.1f}"
        return [Decision("replace", sel.kind, t_s, out, info), self._alarm("replaced", text, t_s, info)]

    def _accept(self, rates, fields, t_s, info):
        self.counters["forwarded"] += 1
        self._remember(rates, fields, t_s)
        info["change_rad_s"] = 0.0
        return [Decision("forward", "certified", t_s, None, info)]

    def _remember(self, rates, fields, t_s):
        self._cmd = np.asarray(rates, float)
        self._cmd_t = t_s
        thrust = fields.get("thrust")
        if thrust is not None and math.isfinite(thrust):
            self._last_thrust = float(thrust)

    def _unchecked(self, reason, fields, t_s, info):
        self.counters["unchecked"] += 1
        if self.config.filter.unchecked == "drop":
            self.counters["dropped"] += 1
            return [Decision("drop", reason, t_s, None, info), self._alarm("unchecked", f"MG setpoint {reason}: dropped", t_s, info)]
        return self._fallback(reason, fields, t_s, info, alarm="unchecked", policy="level" if self.config.filter.fallback == "drop"
                              else self.config.filter.fallback)

    def _fallback(self, reason, fields, t_s, info, alarm, policy=None):
        policy = policy or self.config.filter.fallback
        if policy == "drop":
            self.counters["dropped"] += 1
            return [Decision("drop", reason, t_s, None, info), self._alarm(alarm, f"MG setpoint {reason}: dropped", t_s, info)]
        out = self.fallback_setpoint(fields, policy)
        self.counters["fallback"] += 1
        self._cmd, self._cmd_t = np.zeros(3), t_s
        return [Decision("fallback", reason, t_s, out, info), self._alarm(alarm, f"MG setpoint {reason}: fallback", t_s, info)]

    def fallback_setpoint(self, fields: dict, policy: str) -> dict:
        """Zero body rates under the request's target ids; ``level`` also asks for a level attitude
        at the current heading, ``hold`` ignores the attitude. Thrust is the request's if finite."""
        thrust = fields.get("thrust")
        if thrust is None or not math.isfinite(thrust):
            thrust = self._last_thrust if self._last_thrust is not None else self.config.filter.fallback_thrust
        mask = int(fields.get("type_mask") or 0) & (USE_THRUST_BODY | IGNORE_THROTTLE)
        body = fields.get("thrust_body") or [0.0, 0.0, 0.0]
        if not _finite(body):
            body, mask = [0.0, 0.0, 0.0], mask & ~USE_THRUST_BODY
        if policy == "level":
            yaw = float(self.state.angles[2]) if self.state is not None else 0.0
            q = [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]
        else:
            q, mask = [1.0, 0.0, 0.0, 0.0], mask | IGNORE_ATTITUDE
        ms = fields.get("time_boot_ms")
        return {"time_boot_ms": int(ms) if isinstance(ms, (int, float)) and math.isfinite(ms) else 0,
                "target_system": int(fields.get("target_system") or 0), "target_component": int(fields.get("target_component") or 0),
                "type_mask": mask, "q": q, "body_roll_rate": 0.0, "body_pitch_rate": 0.0, "body_yaw_rate": 0.0,
                "thrust": float(thrust), "thrust_body": [float(v) for v in body]}

    # ------------------------------------------------------------------ alarms
    def alarm(self, kind: str, text: str, t_s: float, info=None) -> Alarm:
        """An alarm raised outside the Monitor (a link dropped): same gating and rate limits."""
        return self._alarm(kind, text, t_s, info)

    def _alarm(self, kind, text, t_s, info=None, force=False) -> Alarm:
        """Nothing alarms while disarmed (``force`` for what matters regardless); rate-limited per kind."""
        send, held = False, 0
        if self.armed or force or kind in ("info", "link"):
            send, held = self.limiter.allow(kind, t_s)
        if send:
            self.counters["alarms"] += 1
            if held:
                text = f"{text} (+{held})"
        else:
            self.counters["alarms_held"] += 1
        return Alarm(kind, severity_of(kind), text, t_s, send, held, dict(info or {}))
