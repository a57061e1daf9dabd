"""Typed configuration: dataclasses loaded from YAML, validated on load.

A field declares what it accepts with ``option(default, lo=, hi=, choices=, doc=, was=)``;
loading checks types, ranges and unknown keys and raises ``ConfigError`` naming the dotted key
and what is allowed; a key under its former name (``was``) still loads. The daemon's sections
are `Checked` (ranges also on construction in code): each is the settings of the component it
configures, so the core takes them as they are. The daemon's tree lives here; the training problem and the simulator scenario use
the same loader from their own packages.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError


def option(default=dataclasses.MISSING, *, lo=None, hi=None, choices=None, doc: str = "", factory=None,
           was: str | None = None):
    """A dataclass field with a documented, checked range; ``was`` is a former name a file may still use."""
    meta = {"lo": lo, "hi": hi, "choices": choices, "doc": doc, "was": was}
    if factory is not None:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


def _check_scalar(value, typ, key: str):
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"{value!r} is not a boolean", "true, false")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"{value!r} is not an integer", "an integer")
        return value
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(key, f"{value!r} is not a number", "a number")
        return float(value)
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"{value!r} is not a string", "a string")
        return value
    raise TypeError(f"unsupported config type {typ!r} at {key}")


def _convert(value, typ, key: str, source):
    origin = typing.get_origin(typ)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(typ) if a is not type(None)]
        if value is None:
            return None
        return _convert(value, args[0], key, source)
    if dataclasses.is_dataclass(typ):
        return from_mapping(typ, value, prefix=key, source=source)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(key, f"{value!r} is not a list", "a list")
        (arg, *rest) = typing.get_args(typ) or (Any,)
        items = [_convert(v, arg, f"{key}[{i}]", source) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(key, f"{value!r} is not a mapping", "a mapping")
        return dict(value)
    if typ is Any:
        return value
    return _check_scalar(value, typ, key)


def _check_range(value, meta, key: str):
    if value is None:
        return
    lo, hi, choices = meta.get("lo"), meta.get("hi"), meta.get("choices")
    allowed = []
    if choices is not None:
        allowed.append(", ".join(map(str, choices)))
        if value not in choices:
            raise ConfigError(key, f"{value!r} is not one of the choices", allowed[0])
    if lo is not None or hi is not None:
        span = f"{'-inf' if lo is None else lo} .. {'inf' if hi is None else hi}"
        values = value if isinstance(value, (list, tuple)) else [value]
        for v in values:
            if (lo is not None and not v >= lo) or (hi is not None and not v <= hi):  # NaN is out of every range
                raise ConfigError(key, f"{value!r} is out of range", span)


def from_mapping(cls, data, prefix: str = "", source=None):
    """Build dataclass ``cls`` from a mapping, checking every key."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(prefix or "(top level)", f"expected a mapping, got {type(data).__name__}", source=source)
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in fields(cls) if f.init}
    data = _renamed(known, data, prefix, source)
    unknown = sorted(set(data) - set(known))
    if unknown:
        key = f"{prefix}.{unknown[0]}" if prefix else str(unknown[0])
        raise ConfigError(key, "unknown key", ", ".join(sorted(known)), source=source)
    kwargs = {}
    for name, f in known.items():
        key = f"{prefix}.{name}" if prefix else name
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(key, "missing", f.metadata.get("doc") or None, source=source)
            continue
        try:
            value = _convert(data[name], hints[name], key, source)
            _check_range(value, f.metadata, key)
        except ConfigError as exc:
            if exc.source is None and source is not None:
                raise ConfigError(exc.key, exc.problem, exc.allowed, source) from None
            raise
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        key = f"{prefix}.{exc.key}" if prefix and not exc.key.startswith(prefix) else exc.key
        raise ConfigError(key, exc.problem, exc.allowed, source) from None


def _renamed(known: dict, data: dict, prefix: str, source) -> dict:
    """``data`` with the former names of fields (``option(was=...)``) read as their names."""
    out = dict(data)
    for name, f in known.items():
        old = f.metadata.get("was")
        if old is not None and old in out:
            if name in out:
                key = f"{prefix}.{old}" if prefix else old
                raise ConfigError(key, f"is the former name of {name}, which is given too", name, source=source)
            out[name] = out.pop(old)
    return out


class Checked:
    """A config dataclass whose ranges and choices are checked on construction too (not only on
    load): the core takes these objects as its settings."""

    def __post_init__(self):
        for f in fields(self):
            _check_range(getattr(self, f.name), f.metadata, f.name)


def to_mapping(obj) -> dict:
    """A config dataclass as plain YAML/JSON-able data."""
    return dataclasses.asdict(obj)


def load_yaml(path) -> dict:
    """Read a YAML mapping; a syntax error names the file and line."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(str(path), f"cannot read: {exc.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(str(path), f"is not valid YAML{where}: {getattr(exc, 'problem', exc)}") from None
    return {} if data is None else data


def load(cls, path):
    """Load and validate a config dataclass from a YAML file."""
    return from_mapping(cls, load_yaml(path), source=str(path))


# --------------------------------------------------------------------------- the daemon's tree
# Sections the daemon issue fills in keep their names here so config files written now still load.


@dataclass(frozen=True)
class FilterConfig(Checked):
    """Setpoint filter (Section V.A, Theorem 2, Algorithm 2): `mavguard.setpoint_filter.SetpointFilter`'s
    settings; the selector's (`SelectorSettings`) are its fields of the same names and the error bounds."""

    mode: str = option("minimax", choices=("minimax", "paper"), doc="minimax: closest safe candidate; paper: Algorithm 2 literally")
    candidates: int = option(64, lo=1, hi=4096, doc="D: perturbed candidates around a request")
    line_candidates: int = option(8, lo=0, hi=256, doc="candidates on the segment from the request to zero rates (minimax)")
    sigma_alpha: float = option(0.1, lo=0.0, hi=10.0, doc="spread of the candidate perturbations (rad/s, Euler rates)")
    state_perturbations: int = option(6, lo=0, hi=1024, doc="M: perturbations of the measured attitude per candidate (worst case)")
    sigma_state: float = option(0.02, lo=0.0, hi=1.0, doc="spread of the attitude perturbations (rad)")
    path_points: int = option(24, lo=0, hi=256, doc="critic checks on the segment zero rates -> request, less one; 0 = Theorem 2 at the request only")
    margin_lipschitz: float | None = option(None, lo=0.0, hi=1e6, doc="how fast the margin may change per rad/s of Euler rate, for the path check between its points; null = estimated from the model's critic")
    max_path_checks: int = option(16, lo=0, hi=4096, doc="perturbed candidates whose own path is checked per decision, at most (bounds the decision time)")
    error_bound: float | None = option(None, lo=0.0, hi=10.0, doc="critic error bound of Theorem 2 (reward units); null = from the model file's error statistics by error_bound_rule")
    error_bound_rule: str = option("auto", choices=("auto", "k_sigma", "max"),
                                   doc="bound a request must clear to pass unchanged. auto: the model file's certification bound (held-out error near the boundary) if it has one, else k_sigma; k_sigma: mean_err + error_bound_k * sigma_err (paper Sec. V.A's own alternative); max: r_err_max (Theorem 2 literally). A replacement clears the maximum error: near the boundary under auto with that field, else r_err_max")
    error_bound_k: float = option(4.0, lo=0.0, hi=100.0, doc="k of the k_sigma rule (never more than r_err_max)")
    fallback: str = option("level", choices=("level", "hold", "drop"),
                           doc="nothing safe: level = level attitude at the current heading with zero rates; hold = zero body rates; drop = send nothing")
    unchecked: str = option("fallback", choices=("fallback", "drop"),
                            doc="a setpoint that cannot be checked (stale, NaN, outside the box, sender, mismatch, signing): send the fallback or nothing")
    max_attitude_age_s: float = option(0.2, lo=0.0, hi=10.0, doc="older attitude is stale: no setpoint is checked against it")
    attitude_setpoints: str = option("forward", choices=("forward", "block"),
                                     doc="SET_ATTITUDE_TARGET without body rates (quaternion only): forward and count, or block")
    allow_senders: list[str] = option(factory=list, doc="SYSID:COMPID of the offboard senders allowed to send setpoints ('*' matches any); empty = anyone")
    fallback_thrust: float = option(0.5, lo=0.0, hi=1.0, doc="thrust of a fallback when the request's is not finite and no checked one was seen")
    seed: int = option(0, lo=0, hi=2**32 - 1, doc="seed of the selector's random perturbations")
    limits: list[dict[str, Any]] | None = option(None, doc="the envelope's limits [{qoi, kind, value, scale?}] the daemon is set for: a model file trained for other limits is refused at start-up; null = check the inputs' and QoIs' names only")
    edge_guard: bool = option(True, doc="at the edge of the trained box: replace a request that would carry the attitude out of the box within edge_horizon_s by one that keeps it inside")
    edge_time_constant_s: float = option(0.05, lo=0.0, hi=5.0, doc="the rate loop's time constant in the edge look-ahead (first order)")
    edge_horizon_s: float | None = option(0.2, lo=0.001, hi=5.0, doc="how far the edge look-ahead looks (s); null = the setpoint period (time since the sender's previous setpoint)")
    edge_margin_rad: float = option(0.03, lo=0.0, hi=0.5, doc="the look-ahead keeps roll and pitch this far inside the box (rad)")


@dataclass(frozen=True)
class DetectorConfig(Checked):
    """Fault detection (Section V.B, eq. 16–17) and the sensor check: the settings of
    `mavguard.detector.FaultDetector` / `SensorCheck` and of the health policy that feeds them."""

    enabled: bool = option(True, doc="run the fault detector (needs a model with a critic)")
    calibration_inputs: int = option(300, lo=1, hi=100000, doc="N: armed inputs used to recalibrate the cutoff")
    k_sigma: float = option(3.0, lo=0.0, hi=100.0, doc="d_e = k * sigma_err")
    debounce: int = option(3, lo=1, hi=1000, doc="consecutive exceedances before an alarm")
    clear_after: int = option(25, lo=1, hi=100000, doc="consecutive samples below clear_ratio * cutoff that clear the alarm")
    clear_ratio: float = option(0.8, lo=0.01, hi=1.0, doc="hysteresis: errors must fall below this share of the cutoff to count as clear")
    min_cutoff_reward: float = option(0.02, lo=0.0, hi=10.0, was="min_cutoff",
                                      doc="floor of the critic error's cutoff (reward units): a quiet calibration never makes it hair-trigger")
    alarm_while_calibrating: bool = option(False, doc="alarm against the model file's cutoff before the recalibration is done")
    sensor_check: bool = option(True, doc="also compare the gyro's Euler rates with the Kalman filter's from the angle sequence (needs no critic)")
    sensor_k_sigma: float = option(6.0, lo=0.0, hi=100.0, doc="sensor check cutoff: mean + k sigma of the calibration's disagreement")
    sensor_min_cutoff_rad_s: float = option(0.3, lo=0.0, hi=100.0, was="sensor_min_rad_s",
                                            doc="floor of the sensor check cutoff (rad/s): filter lag in a quick manoeuvre stays below it")
    tracking_time_constant_s: float = option(0.05, lo=0.0, hi=5.0,
                                             doc="expected rate-loop lag: the command is low-passed with it before the critic sees it (0 = raw)")
    stream_timeout_s: float = option(0.5, lo=0.01, hi=10.0, doc="a setpoint stream is active while the last checked setpoint is younger than this")
    offboard_modes: list[int] = option(factory=lambda: [6 << 16, 4],
                                       doc="HEARTBEAT custom_mode values in which the vehicle flies the offboard setpoints "
                                           "(PX4 OFFBOARD = 393216, ArduCopter GUIDED = 4); [] = any mode")
    statistic: str = option("standardized", choices=("standardized", "paper"),
                            doc="standardized: eq. 16's residual over its expected size at the input and manoeuvre, against z_limit; "
                                "paper: eq. 16-17 as printed (|r - rbar| against mean + k sigma of the calibration), for Fig. 15")
    z_limit: float = option(6.0, lo=0.5, hi=1000.0, doc="standardized statistic: the cutoff's floor (in expected sizes)")
    window_check: bool = option(True, doc="standardized statistic only: also sum the squared standardized QoI residuals (measured QoIs "
                                          "against q(a), over dq; their consecutive differences by default) of the last window_inputs "
                                          "offboard inputs: sees a rise of the sensors' noise that single inputs do not (Fig. 15)")
    window_inputs: int = option(6, lo=1, hi=12, doc="W: judged inputs (differences) the window check sums (its exact cutoff takes 2 s to compute at 12)")
    window_of: str = option("differences", choices=("differences", "levels"),
                            doc="differences: of consecutive judged inputs' residuals (over sqrt 2): white sensor noise keeps its "
                                "spread, a slowly varying model error (tracking, filter lag at 100 Hz) cancels; levels: the residuals "
                                "themselves, which also see a slow error (a weak rate loop) but not only faults in hard flying")
    window_alpha: float = option(1e-6, lo=1e-15, hi=0.1,
                                 doc="tail probability of the window check's cutoff with white residuals (per window, no fault; "
                                     "overlapping differences: their exact law, not chi-square)")
    tracking_uncertainty: float = option(1.0, lo=0.0, hi=10.0,
                                         doc="in a transient the vehicle may be off the lag model by this share of the demand's distance from it")
    kf_lag_s: float = option(0.05, lo=0.0, hi=1.0,
                             doc="the Kalman filter's Euler rates trail changing ones by about this: the expected error is this times their rate of change")
    critic_error_quantile: float = option(0.995, lo=0.5, hi=0.99999,
                                          doc="the critic's error scale per bin of rbar: this quantile of the held-out errors")
    sensor_statistic: str = option("nis", choices=("nis", "gap"),
                                   doc="nis: the gyro carries the measured attitude forward, innovation against its covariance (chi-square); "
                                       "gap: the largest gap between the gyro's and the Kalman filter's Euler rates against a calibrated cutoff")
    gyro_noise_rad_s: float = option(0.005, lo=1e-6, hi=10.0, doc="standard deviation of the gyro's body rates (rad/s)")
    nis_windows_s: list[float] = option(factory=lambda: [0.1, 0.4], lo=0.005, hi=10.0,
                                        doc="spans over which the gyro carries the attitude forward (s): short reacts fast, long sees small biases")
    nis_alpha: float = option(1e-7, lo=1e-15, hi=0.1, doc="chi-square tail probability of the NIS cutoff (per sample and window, no fault)")
    nis_time_resolution_s: float = option(0.0005, lo=0.0, hi=0.1, doc="timestamp resolution (half of time_boot_ms' 1 ms)")
    tracking_check: bool = option(True, doc="also check that the vehicle follows the offboard body rates (gyro one sample ahead of a rate-loop model)")
    rate_time_constants_s: list[float] = option(factory=lambda: [0.05, 0.05, 0.1], lo=0.001, hi=5.0,
                                                doc="the vehicle's rate-loop time constant per axis (roll, pitch, yaw), for the tracking check "
                                                    "and for how long the window check allows for a command flown briefly")
    rate_tau_uncertainty: float = option(0.3, lo=0.0, hi=10.0, doc="how well those time constants are known (a share of the lag's step)")
    command_latency_s: float = option(0.02, lo=0.0, hi=1.0,
                                      doc="how late a command may take effect at the vehicle, and a sample reach us, beyond the link's quickest: the tracking "
                                          "check counts every command let through from this long before an interval as possibly in force, "
                                          "and does not judge a sample that came later than this")
    tracking_window: int = option(10, lo=1, hi=1000, doc="samples whose standardized squares the tracking check sums (chi-square dof)")
    tracking_alpha: float = option(1e-10, lo=1e-15, hi=0.1,
                                   doc="chi-square tail probability of the tracking check's cutoff (the rate-loop model is rougher than the sensors')")
    gain_check: bool = option(True, doc="with the tracking check: also fit the rate loop's gain relative to rate_time_constants_s over "
                                        "gain_window intervals and alarm where it is surely below gain_min (a loop that lost its gain)")
    gain_window: int = option(50, lo=3, hi=1000, doc="intervals (ATTITUDE samples) over which the rate loop's gain is fitted")
    gain_min: float = option(0.6, lo=0.01, hi=1.0, doc="a rate loop slower than this share of the modelled one is a fault")
    gain_alpha: float = option(1e-9, lo=1e-15, hi=0.1, doc="one-sided normal tail probability of the gain check's cutoff (per fit, no fault)")
    frozen_samples: int = option(5, lo=0, hi=10000, doc="this many exactly equal readings in a row on one axis: a stuck sensor (0 = off)")


@dataclass(frozen=True)
class EstimatorConfig(Checked):
    """Attitude Kalman filter (Euler rates from the angle sequence): `mavguard.estimator.AttitudeEstimator`'s settings."""

    angle_noise_rad: float = option(0.003, lo=1e-6, hi=1.0, doc="standard deviation of the measured angles (rad)")
    accel_psd_rad2_s3: float = option(30.0, lo=1e-6, hi=1e6, was="accel_noise_rad_s2",
                                      doc="spectral density of the white angular acceleration that drives the rates ((rad/s^2)^2 s = rad^2/s^3)")
    initial_rate_std_rad_s: float = option(2.0, lo=1e-6, hi=100.0, doc="prior spread of the Euler rates when the filter (re)starts (rad/s)")
    max_gap_s: float = option(0.5, lo=0.001, hi=60.0, doc="a longer gap between ATTITUDE samples restarts the filter")
    singular_pitch_rad: float = option(1.4, lo=0.5, hi=1.57,
                                       doc="beyond this |pitch| the Euler rates are near-singular: nothing is judged from them")
    unwrap: bool = option(True, doc="unwrap roll as well as yaw and follow pitch over ±90°; false = yaw only, to replay logs recorded so")


@dataclass(frozen=True)
class RcConfig(Checked):
    """The pilot's sticks (RC_CHANNELS) as demanded body rates, like an ACRO rate map."""

    enabled: bool = option(True, doc="read RC_CHANNELS and warn before a demanded manoeuvre leaves the envelope")
    roll_channel: int = option(1, lo=1, hi=18, doc="RC channel of the roll stick (1-based)")
    pitch_channel: int = option(2, lo=1, hi=18, doc="RC channel of the pitch stick")
    yaw_channel: int = option(4, lo=1, hi=18, doc="RC channel of the yaw stick")
    pwm_min_us: int = option(1000, lo=500, hi=2500, doc="stick fully low/left (us)")
    pwm_mid_us: int = option(1500, lo=500, hi=2500, doc="stick centred (us)")
    pwm_max_us: int = option(2000, lo=500, hi=2500, doc="stick fully high/right (us)")
    deadband_us: int = option(10, lo=0, hi=500, doc="no demand within this many us of the centre")
    max_rates_rad_s: list[float] = option(factory=lambda: [3.5, 3.5, 2.0], lo=0.0, hi=30.0,
                                          doc="full stick = these body rates (roll, pitch, yaw), rad/s")
    expo: float = option(0.0, lo=0.0, hi=1.0, doc="stick expo: demand = (1 - expo) x + expo x^3")
    reverse_pitch: bool = option(False, doc="false: high PWM on the pitch channel is nose up (stick back, ArduPilot's default); true: the reverse")
    rate_modes: list[int] = option(factory=lambda: [1, 5 << 16],
                                   doc="HEARTBEAT custom_mode values that fly the sticks as rates (ArduCopter ACRO = 1, PX4 ACRO = 327680)")


@dataclass(frozen=True)
class AlarmConfig(Checked):
    """STATUSTEXT alarms."""

    min_interval_s: float = option(1.0, lo=0.0, hi=3600.0, doc="at most one STATUSTEXT of each kind per this many seconds")
    per_kind_interval_s: dict[str, float] = option(factory=lambda: {"fault": 0.5}, doc="overrides of min_interval_s by kind (fault, sensor, tracking, frozen, replaced, fallback, unchecked, envelope, ...)")
    to_vehicle: bool = option(True, doc="also send alarms towards the flight controller (its log keeps them)")
    source: str = option("own", choices=("own", "autopilot", "both"),
                         doc="who alarms come from on the --out links: own = mavguard's component (identity.component_id); "
                             "autopilot = the vehicle's own (sysid, compid), which MAVProxy shows (the vehicle's messages "
                             "are then renumbered on those links; README); both = each alarm twice")
    envelope_margin: float = option(0.0, lo=-1.0, hi=1.0, doc="warn when the pilot's demand has an SVM decision below this")


@dataclass(frozen=True)
class IdentityConfig(Checked):
    """Who mavguard is on the link."""

    system_id: int | None = option(None, lo=1, hi=255, doc="system id of mavguard's own messages; null = the vehicle's, learned from its HEARTBEAT")
    component_id: int = option(191, lo=1, hi=255, doc="component id (MAV_COMP_ID_ONBOARD_COMPUTER = 191)")
    mav_type: int = option(18, lo=0, hi=255, doc="HEARTBEAT type (MAV_TYPE_ONBOARD_CONTROLLER = 18)")
    heartbeat_hz: float = option(1.0, lo=0.0, hi=50.0, doc="own HEARTBEAT rate (0 = none)")
    setpoint_source: str = option("mavguard", choices=("mavguard", "sender"),
                                  doc="source ids of replaced setpoints: mavguard's own, or the original sender's")
    vehicle_types: list[int] = option(factory=lambda: [2, 3, 4, 13, 14, 15], doc="MAV_TYPEs the quadrotor model fits (multirotors); another type is a model mismatch")


@dataclass(frozen=True)
class LinkConfig(Checked):
    """Links and signing."""

    baud: int = option(115200, lo=1200, hi=12000000, doc="serial baud rate when the connection string gives none (DEVICE,BAUD)")
    reopen_delay_s: float = option(0.5, lo=0.01, hi=60.0, doc="first wait before re-opening a link that failed (doubles up to reopen_max_s)")
    reopen_max_s: float = option(5.0, lo=0.01, hi=600.0, doc="longest wait between re-open attempts")
    vehicle_timeout_s: float = option(3.0, lo=0.1, hi=600.0, doc="no HEARTBEAT from the vehicle for this long: link lost alarm")
    route_between_outs: bool = option(True, doc="forward messages from one --out to the other --out links too (a ground station sees the companion)")
    setpoint_queue: int = option(8, lo=1, hi=4096, doc="of the setpoints one sender has waiting when the daemon reads, the newest this many are decided and the older ones dropped as superseded (counted, logged): a flood cannot queue up")
    busy_poll_s: float = option(0.0, lo=0.0, hi=10.0, doc="after a message, poll for the next one without sleeping for this long: the CPU and its caches stay warm, which cuts the added latency, and a core stays busy; 0 = off (sleep in select)")
    master_key: str | None = option(None, doc="MAVLink 2 signing key of the flight-controller link: 64 hex digits, or a passphrase (SHA-256 of it, as MAVProxy)")
    out_keys: list[str | None] = option(factory=list, doc="signing keys of the --out links in order (null = unsigned link)")
    allow_unsigned: list[str] = option(factory=lambda: ["RADIO_STATUS"], doc="message names accepted unsigned on a signed link (never SET_ATTITUDE_TARGET)")


@dataclass(frozen=True)
class LogConfig(Checked):
    """The decision log."""

    decision_log: str | None = option(None, doc="JSON-lines file of every setpoint decision and alarm; null = none")
    counters_interval_s: float = option(5.0, lo=0.1, hi=3600.0, doc="write the counters to the log this often")


@dataclass(frozen=True)
class DaemonConfig(Checked):
    """The whole daemon configuration (``config/daemon.yaml``)."""

    filter: FilterConfig = option(factory=FilterConfig, doc="setpoint filter")
    detector: DetectorConfig = option(factory=DetectorConfig, doc="fault detector")
    estimator: EstimatorConfig = option(factory=EstimatorConfig, doc="attitude Kalman filter")
    rc: RcConfig = option(factory=RcConfig, doc="pilot's sticks")
    alarms: AlarmConfig = option(factory=AlarmConfig, doc="STATUSTEXT alarms")
    identity: IdentityConfig = option(factory=IdentityConfig, doc="mavguard's own ids")
    links: LinkConfig = option(factory=LinkConfig, doc="links and signing")
    log: LogConfig = option(factory=LogConfig, doc="decision log")
