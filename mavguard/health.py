"""Health checks on the vehicle's ATTITUDE: the Kalman filter, eq. 16–17, the sensor checks and
the outside-envelope warning.

Each sample comes in two steps. `Health.sample` at once: what the setpoint filter needs (the
angles, their age, whether they are in the trained box) and the demanded rates low-passed
through the rate loop's lag. `Health.finish` later (the daemon defers it; tests do it at once;
replay finishes a few hundred samples together, `Health.finish_batch`, whose per-sample maths is
`mavguard.health_rows`): the Kalman filter's Euler rates, the QoIs ``[p, phi_dot, theta_dot]``, margin and
reward; the fault detector on the critic's error while armed in the box (``detector.statistic``:
``standardized``, eq. 16's residual over its expected size, `mavguard.residual`; or ``paper``,
eq. 16–17 as printed), and beside ``standardized`` a windowed test of the QoIs' part of that
residual (`mavguard.window`: sees a noise rise no single input shows); the sensor checks, which need no critic (``detector.sensor_statistic``:
``nis``, the gyro carrying the attitude forward, `mavguard.consistency`; or ``gap``, the gyro's
Euler rates against the Kalman filter's), and the frozen-sensor check; and a WARNING when the
measured state stays outside the envelope. Where the pitch is near ±90° (the estimator's
``singular`` band, and 0.25 s after it) the Euler rates are not judged: no QoIs, no critic check, no envelope warning,
one NOTICE that says so; the NIS check goes on (quaternions have no singularity). Settings:
`DetectorConfig`, `EstimatorConfig`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .alarms import Event
from .config import DetectorConfig, EstimatorConfig
from .decode import Attitude
from .consistency import FrozenCheck, GyroAttitudeCheck
from .detector import FaultDetector, SensorCheck, model_cutoff
from .errors import SingularAttitudeError
from .estimator import AttitudeEstimator
from .health_rows import NO_INPUT, OUT_OF_BOX, Step, evaluate
from .kinematics import body_to_euler_rates
from .residual import CriticErrorModel
from .tracking import TrackingCheck, TransitDelay
from .window import WindowCheck

SETTLE_AFTER_SINGULAR_S = 0.25
"""After the singular band the filter's Euler rates catch up with the jump they did not see: not judged for this long."""

OUTSIDE_SAMPLES = 5
"""Samples in a row outside the envelope before the WARNING."""
INSIDE_AGAIN_MARGIN = 0.05
"""Margin that ends an excursion (so one hovering at the boundary warns once)."""


@dataclass(slots=True)  # not frozen: a frozen __init__ costs ~1 us more, on the ATTITUDE's path
class VehicleState:
    """The latest ATTITUDE sample, decoded and evaluated (the evaluated half NaN until finished)."""

    t_s: float
    vehicle_t_s: float
    angles_rad: np.ndarray
    body_rates_rad_s: np.ndarray
    euler_rates_gyro_rad_s: np.ndarray
    euler_rates_kf_rad_s: np.ndarray
    qois: np.ndarray
    """``[p, phi_dot, theta_dot]`` (rad/s): the gyro's roll rate and the Kalman filter's Euler rates."""
    margin: float
    reward: float
    in_box: bool
    armed: bool
    fault_err: float = math.nan
    fault_cutoff: float = math.nan


@dataclass(slots=True)  # not frozen: a frozen __init__ costs ~1 us more, on the ATTITUDE's path
class PendingSample:
    """What `Health.finish` needs of a sample, as it was when the sample came."""

    state: VehicleState
    dt_s: float | None
    commanded: bool
    demand_rad_s: np.ndarray
    raw_demand_rad_s: np.ndarray = None
    flown_command: bool = False
    """The demand is an offboard body-rate command the vehicle flies (not a fallback, not the sticks)."""
    demand_span_rad_s: np.ndarray | None = None
    """Per axis, how far apart the commands that may have been in force since the previous sample lie."""
    remembered_span_rad_s: np.ndarray | None = None
    """Per axis, the largest of the recent intervals' spans, each decayed as the rate loop forgets it
    (`Health._remember`; None where not flown): how far the body rates may still be off a model that saw only the latest command."""
    in_step: bool = True
    """The sample came on time with no fallback in force, and so did those of the last
    ``settle_after_late_s``: what the vehicle flew is what we let through."""


class Health:
    """``sample(attitude, armed, command, pilot_rates_rad_s)`` → (state, pending);
    ``finish(pending, armed)`` → (finished state, events)."""

    def __init__(self, model, settings: DetectorConfig, estimator: EstimatorConfig):
        self.model = model
        self.settings = settings
        self.notes: list[str] = []
        self.estimator = AttitudeEstimator(estimator)
        self.standardized = settings.statistic == "standardized"
        self.detector: FaultDetector | None = None
        self.window: WindowCheck | None = None
        """The windowed QoI check beside the per-input one (standardized only; `mavguard.window`)."""
        self.critic_error: CriticErrorModel | None = None
        if settings.enabled and model.critic is not None:
            if self.standardized:
                self.critic_error = _critic_error_of(model, settings.critic_error_quantile)
                self.detector = FaultDetector(settings.z_limit, settings, floor=settings.z_limit)
                self.window = WindowCheck(settings) if settings.window_check else None
            else:
                try:
                    initial = model_cutoff(model.error_stats, settings.k_sigma)
                except ValueError:
                    initial = 1.0
                    self.notes.append("the model has no error statistics: the detector starts from a cutoff of 1.0")
                self.detector = FaultDetector(initial, settings)
        checks = settings.enabled and settings.sensor_check
        self.sensor_check = SensorCheck(settings) if checks and settings.sensor_statistic == "gap" else None
        self.gyro_check = GyroAttitudeCheck(settings, estimator.angle_noise_rad) if checks and settings.sensor_statistic == "nis" else None
        self.frozen = FrozenCheck(settings) if checks else None
        self.tracking = TrackingCheck(settings) if checks and settings.tracking_check else None
        self._previous: PendingSample | None = None
        self.transit = TransitDelay()
        self._measured_t_s = -math.inf
        self._in_step_from_t_s = -math.inf
        self.settle_after_late_s = 3.0 * max(settings.rate_time_constants_s)
        """After a late sample, or a fallback (its attitude controller's rates), the vehicle may have
        flown other rates than we think: the rate loop forgets them in a few of its time constants."""
        self.late_samples = 0
        """Samples that came later than ``command_latency_s``: from each, for ``settle_after_late_s``,
        neither the critic's detector nor the tracking check judges (the sensor checks do: they
        need only the sample itself)."""
        self._singular = False
        self._judged_from_t_s = -math.inf
        self._prev_q_a: list | None = None
        self.demand_rad_s = np.zeros(3)
        """The demanded body rates low-passed with ``tracking_time_constant_s`` (what the vehicle should fly)."""
        self._remembered_span: list[float] | None = None
        self._outside_n = 0
        self._outside = False

    def _demand(self, t_s, command, pilot_rates_rad_s, custom_mode=None) -> tuple[np.ndarray, bool, bool]:
        """Body rates the vehicle should be following: the checked command while the vehicle is in
        an offboard mode (``detector.offboard_modes``; a stream before the mode switch is not
        flown), else the pilot's in a rate mode, else zero; whether anything demands them; whether
        they are offboard body rates the vehicle flies."""
        modes = self.settings.offboard_modes
        offboard = not modes or custom_mode is None or custom_mode in modes
        if offboard and t_s - command.t_s < self.settings.stream_timeout_s:
            return command.body_rates_rad_s, True, not command.fallback
        if pilot_rates_rad_s is not None:
            return pilot_rates_rad_s, True, False
        return np.zeros(3), False, False

    def sample(self, att: Attitude, armed: bool, command, pilot_rates_rad_s, custom_mode: int | None = None,
               recent_commands=()) -> tuple[VehicleState, PendingSample]:
        """``command`` is the filter's latest `Command` and ``recent_commands`` those before it,
        oldest first; ``pilot_rates_rad_s`` the sticks' demand when they fly rates, else None;
        ``custom_mode`` the vehicle's HEARTBEAT mode."""
        angles = np.array(att.angles_rad, float)
        body = np.array(att.body_rates_rad_s, float)
        box = self.model.box
        in_box = all(lo <= a <= hi for a, lo, hi in zip(att.angles_rad, box.lower, box.upper))  # the first three bounds
        demand, commanded, flown = self._demand(att.t_s, command, pilot_rates_rad_s, custom_mode)
        latency, delay = self.settings.command_latency_s, self.transit.update(att.t_s, att.vehicle_t_s)
        fallback = self.standardized and commanded and not flown and demand is not pilot_rates_rad_s  # its own controller flies
        if delay > latency or fallback:  # held back on the link, or a fallback in force: which rates were flown is not known
            self.late_samples += delay > latency
            self._in_step_from_t_s = att.t_s + self.settle_after_late_s
        in_step = att.t_s >= self._in_step_from_t_s
        span, flown = None, flown and in_step
        if flown:
            span, flown = self._command_span(recent_commands, self._measured_t_s - latency, att.t_s)
        remembered = self._remember(span, att.dt_s) if flown else None
        if not flown:
            self._remembered_span = None  # the window check does not judge this sample, and starts again
        self._measured_t_s = att.t_s - delay  # when it was measured, on our clock
        if att.dt_s is not None and att.dt_s > 0:
            tau = self.settings.tracking_time_constant_s
            gain = 1.0 if tau <= 0 else 1.0 - math.exp(-att.dt_s / tau)
            self.demand_rad_s = self.demand_rad_s + gain * (demand - self.demand_rad_s)
        nan3 = np.full(3, math.nan)
        state = VehicleState(att.t_s, att.vehicle_t_s, angles, body, nan3, nan3, nan3, math.nan, math.nan, in_box, armed)
        return state, PendingSample(state, att.dt_s, commanded, self.demand_rad_s, np.asarray(demand, float), flown, span,
                                    remembered, in_step)

    def _remember(self, span, dt_s) -> np.ndarray:
        """The span of this interval's commands beside the earlier intervals', each decayed by
        ``exp(-t / tau)`` per axis (``rate_time_constants_s``), the largest kept. A command in force
        for part of an interval moves the body rates by up to its distance from the latest command
        times ``1 - exp(-t_in_force / tau)``, and the rate loop forgets that as ``exp(-t / tau)``:
        a model that low-passes only the latest command (``demand_rad_s``) is off by that long after
        the interval's span leaves the ``command_latency_s`` look-back. On our clock the time in
        force is not known (the daemon itself may be late with the next command: a replacement
        flown 6 ms before the stream's next setpoint, under load), so the whole span is kept."""
        now = [0.0, 0.0, 0.0] if span is None else [abs(float(v)) for v in span]
        before = self._remembered_span
        if before is not None and dt_s:
            now = [max(v, b * math.exp(-dt_s / tau)) for v, b, tau in zip(now, before, self.settings.rate_time_constants_s)]
        self._remembered_span = now
        return np.array(now)

    @staticmethod
    def _command_span(commands, from_t_s, to_t_s) -> tuple[np.ndarray | None, bool]:
        """The per-axis spread of the commands in force at some time in ``[from_t_s, to_t_s]`` (the
        latest before ``from_t_s`` and every one after it), and whether the vehicle flew body rates
        all along (no fallback among them)."""
        lo = hi = None
        for cmd in reversed(commands):
            if cmd.t_s > to_t_s:
                continue
            if cmd.fallback:
                return None, False
            lo = cmd.body_rates_rad_s if lo is None else np.minimum(lo, cmd.body_rates_rad_s)
            hi = cmd.body_rates_rad_s if hi is None else np.maximum(hi, cmd.body_rates_rad_s)
            if cmd.t_s <= from_t_s:
                break
        return (None, True) if lo is None else (hi - lo, True)

    def finish(self, pending: PendingSample, armed: bool) -> tuple[VehicleState, list[Event]]:
        """The rest of a sample (module docstring); ``armed`` is the vehicle's state now (the
        detector and sensor check go by the sample's). A batch of one (`finish_batch`)."""
        return self.finish_batch([(pending, armed)])[0]

    def finish_batch(self, items) -> list[tuple[VehicleState, list[Event]]]:
        """`finish` of ``(pending, armed)`` pairs, in order: the estimator sample by sample, the
        per-sample maths of all of them at once (`mavguard.health_rows`), then the sequential checks
        sample by sample. The same results as finishing them one by one."""
        steps = [self._step(pending) for pending, _ in items]
        margins, judged, self._prev_q_a = evaluate(self.model, self.settings, self.critic_error, steps, self._prev_q_a,
                                                   self.window is not None)
        nis = self.gyro_check.nis_rows([s.nis_pairs for s in steps]) if self.gyro_check is not None else [None] * len(steps)
        return [self._judge(step, margin, j, n, armed)
                for step, margin, j, n, (_, armed) in zip(steps, margins.tolist(), judged, nis, items)]

    def _step(self, pending: PendingSample) -> Step:
        """The estimator's half of `finish`: the Kalman filter's Euler rates, the singular band, the QoIs."""
        state, dt = pending.state, pending.dt_s
        angles, body, t_s = state.angles_rad, state.body_rates_rad_s, state.t_s
        _, euler_kf = self.estimator.step(angles, dt)
        if self.estimator.singular:
            self._judged_from_t_s = t_s + SETTLE_AFTER_SINGULAR_S
        singular = t_s < self._judged_from_t_s
        try:
            euler_gyro = np.array(body_to_euler_rates(angles[0], angles[1], *body), float)
        except SingularAttitudeError:
            euler_gyro = np.full(3, np.nan)
        out = []
        if singular:
            euler_kf = euler_gyro = np.full(3, np.nan)
            if not self._singular and state.armed:
                out.append(Event("singular", f"MG pitch {math.degrees(angles[1]):.0f}deg: rates not judged", t_s))
        self._singular = singular
        judged = self.detector is not None and state.armed and state.in_box and not singular and pending.in_step
        var = self.estimator.rate_variances.tolist() if judged and self.standardized else None
        pairs = None  # the NIS check's windows (`GyroAttitudeCheck.advance`): armed samples only, as it judges
        if self.gyro_check is not None and state.armed:
            pairs = self.gyro_check.advance(state.vehicle_t_s, angles, body, self.estimator.settings.max_gap_s)
        return Step(pending, euler_gyro, euler_kf, np.array([body[0], euler_kf[0], euler_kf[1]]), judged, var, out, pairs)

    def _judge(self, step: Step, margin: float, judged, nis, armed: bool) -> tuple[VehicleState, list[Event]]:
        """The sequential half of `finish`, with `health_rows.evaluate`'s values for the sample and
        its NIS windows' (`GyroAttitudeCheck.nis_rows`)."""
        pending = step.pending
        state, dt, qois, out = pending.state, pending.dt_s, step.qois, step.events
        t_s = state.t_s
        err, cutoff = math.nan, math.nan
        if step.judged:
            err, cutoff, event, axis, window = self._detect(judged)
            if event == "raised":
                if self.standardized:
                    text = f"MG FAULT critic z {err:.1f}>{cutoff:.1f} {axis}"
                else:
                    text = f"MG FAULT critic err {err:.3f}>{cutoff:.3f}"
                out.append(Event("fault", text, t_s, {"err": round(err, 5), "cutoff": round(cutoff, 5)}
                                 | ({"axis": axis} if self.standardized else {})))
            elif event == "cleared":
                out.append(Event("fault_cleared", "MG fault cleared", t_s, {"cutoff": round(cutoff, 5)}))
            out += self._window_events(window, t_s)
        elif self.window is not None:
            self.window.reset()
        if state.armed:
            out += self._sensors(state, dt, step.euler_gyro, step.euler_kf, nis)
            out += self._track(pending)
        self._previous = pending
        done = VehicleState(state.t_s, state.vehicle_t_s, state.angles_rad, state.body_rates_rad_s, step.euler_gyro,
                            step.euler_kf, qois, margin, -abs(margin), state.in_box, state.armed, err, cutoff)  # replace's, built directly
        return done, out + self._check_outside(margin, qois, t_s, armed)

    def _sensors(self, state, dt, euler_gyro, euler_kf, nis_windows):
        """The checks that need no critic: frozen readings, and the gyro against the attitude."""
        out, t_s = [], state.t_s
        if self.frozen is not None:
            channel, event = self.frozen.update(state.angles_rad.tolist() + state.body_rates_rad_s.tolist())
            if event == "raised":
                sensor = "attitude" if channel in ("roll", "pitch", "yaw") else "gyro"
                out.append(Event("frozen", f"MG FAULT {sensor} {channel} frozen", t_s, {"channel": channel}))
            elif event == "cleared":
                out.append(Event("frozen_cleared", "MG sensor readings move again", t_s))
        if self.gyro_check is not None:
            nis, axis, event = self.gyro_check.judge(nis_windows)
            check = self.gyro_check.detector
            if event == "raised":
                out.append(Event("sensor", f"MG FAULT gyro/attitude NIS {nis:.0f}>{check.cutoff:.0f} {axis}", t_s,
                                 {"nis": round(nis, 2), "cutoff": round(check.cutoff, 2), "axis": axis}))
            elif event == "cleared":
                out.append(Event("sensor_cleared", "MG gyro/attitude agree again", t_s))
        if self.sensor_check is not None and dt is not None and np.all(np.isfinite(euler_gyro)) and np.all(np.isfinite(euler_kf)):
            diff = np.abs(euler_gyro - euler_kf)
            gap = float(diff.max())
            event = self.sensor_check.update(gap)
            if event == "raised":
                axis = "rpy"[int(np.argmax(diff))]
                out.append(Event("sensor", f"MG FAULT gyro/attitude disagree {axis} {gap:.2f}", t_s,
                                 {"gap_rad_s": round(gap, 4), "cutoff": round(self.sensor_check.cutoff, 4)}))
            elif event == "cleared":
                out.append(Event("sensor_cleared", "MG gyro/attitude agree again", t_s))
        return out

    def _track(self, pending):
        """The tracking check (`mavguard.tracking`) over the interval since the previous sample."""
        prev = self._previous
        if self.tracking is None:
            return []
        if not (pending.flown_command and prev is not None and prev.flown_command and pending.dt_s):
            self.tracking.reset()
            return []
        stat, axis, event, fit = self.tracking.update(pending.dt_s, prev.raw_demand_rad_s, pending.raw_demand_rad_s,
                                                      prev.state.body_rates_rad_s, pending.state.body_rates_rad_s,
                                                      pending.demand_span_rad_s)
        check, t_s, out = self.tracking.detector, pending.state.t_s, []
        if event == "raised":
            out.append(Event("tracking", f"MG FAULT not following {axis} chi2 {stat:.0f}>{check.cutoff:.0f}", t_s,
                             {"check": "tracking", "stat": round(stat, 2), "cutoff": round(check.cutoff, 2), "axis": axis}))
        elif event == "cleared":
            out.append(Event("tracking_cleared", "MG vehicle follows commands again", t_s))
        if fit.event == "raised":  # the rate loop's gain over a window (`mavguard.tracking.GainCheck`)
            out.append(Event("tracking", f"MG FAULT not following {fit.axis} gain {fit.gain:.2f}<{self.settings.gain_min:g}", t_s,
                             {"check": "gain", "stat": round(fit.stat, 2), "gain": round(fit.gain, 3), "axis": fit.axis}))
        elif fit.event == "cleared":
            out.append(Event("tracking_cleared", "MG rate loop gain as modelled again", t_s, {"check": "gain"}))
        return out

    def _detect(self, judged):
        """eq. 16 at a judged sample, from `health_rows.evaluate`'s ``(kind, statistic, axis, e)``: as
        printed against the cutoff, or standardized by its expected size (`mavguard.residual`).
        Returns (statistic, cutoff, event, axis, the window check's result or None if it judged nothing)."""
        kind, stat, axis, e = judged
        if kind == NO_INPUT:
            return math.nan, math.nan, None, None, None
        if kind == OUT_OF_BOX:
            return math.nan, self.detector.cutoff, None, None, None
        window = None if e is None else self.window.update(e)
        return stat, self.detector.cutoff, self.detector.update(stat), axis, window

    def _window_events(self, result, t_s):
        """The window check's alarm or clearing for the input `_detect` just judged (``result`` None:
        it judged nothing, and the window empties)."""
        if self.window is None:
            return []
        if result is None:
            self.window.reset()
            return []
        stat, axis, event = result
        cutoff = self.window.detector.cutoff
        if event == "raised":
            return [Event("fault", f"MG FAULT critic window chi2 {stat:.0f}>{cutoff:.0f} {axis}", t_s,
                          {"check": "window", "stat": round(stat, 2), "cutoff": round(cutoff, 2), "axis": axis})]
        if event == "cleared":
            return [Event("fault_cleared", "MG critic window fault cleared", t_s, {"check": "window", "cutoff": round(cutoff, 2)})]
        return []

    def _check_outside(self, margin, qois, t_s, armed):
        """The measured state outside the envelope for 5 samples in a row: one WARNING per excursion."""
        if not armed or not math.isfinite(margin):
            return []
        if margin < 0.0:
            self._outside_n += 1
            if self._outside_n >= OUTSIDE_SAMPLES and not self._outside:
                self._outside = True
                return [Event("outside", f"MG outside envelope p {qois[0]:.1f} rad/s", t_s,
                              {"margin": round(margin, 4), "qois": [round(float(v), 4) for v in qois]})]
        else:
            self._outside_n = 0
            if margin > INSIDE_AGAIN_MARGIN:
                self._outside = False
        return []


def _critic_error_of(model, quantile: float) -> CriticErrorModel:
    """The model's critic error model, fitted once per loaded model (`CriticErrorModel.fit`)."""
    cache = model.__dict__.setdefault("_critic_error_models", {})
    if quantile not in cache:
        cache[quantile] = CriticErrorModel.fit(model, quantile=quantile)
    return cache[quantile]
