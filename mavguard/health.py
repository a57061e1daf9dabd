"""Health checks on the vehicle's ATTITUDE: the Kalman filter, eq. 16–17, the sensor check and
the outside-envelope warning.

Each sample comes in two steps. `Health.sample` at once: what the setpoint filter needs (the
angles, their age, whether they are in the trained box) and the demanded rates low-passed
through the rate loop's lag. `Health.finish` later (the daemon defers it; replay and tests do it
at once): the Kalman filter's Euler rates, the QoIs ``[p, phi_dot, theta_dot]``, margin and
reward; the fault detector (eq. 16–17) on the critic's error while armed in the box; the sensor
check (the gyro's Euler rates against the Kalman filter's: not in the paper, but a sensor fault
breaks it whatever the critic's quality); and a WARNING when the measured state stays outside
the envelope. Settings: `DetectorConfig`, `EstimatorConfig`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .alarms import Event
from .config import DetectorConfig, EstimatorConfig
from .decode import Attitude
from .detector import FaultDetector, SensorCheck, model_cutoff
from .errors import SingularAttitudeError
from .estimator import AttitudeEstimator
from .kinematics import body_to_euler_rates

OUTSIDE_SAMPLES = 5
"""Samples in a row outside the envelope before the WARNING."""
INSIDE_AGAIN_MARGIN = 0.05
"""Margin that ends an excursion (so one hovering at the boundary warns once)."""


@dataclass(frozen=True)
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


@dataclass(frozen=True)
class PendingSample:
    """What `Health.finish` needs of a sample, as it was when the sample came."""

    state: VehicleState
    dt_s: float | None
    commanded: bool
    demand_rad_s: np.ndarray


class Health:
    """``sample(attitude, armed, command, pilot_rates_rad_s)`` → (state, pending);
    ``finish(pending, armed)`` → (finished state, events)."""

    def __init__(self, model, settings: DetectorConfig, estimator: EstimatorConfig):
        self.model = model
        self.settings = settings
        self.notes: list[str] = []
        self.estimator = AttitudeEstimator(estimator)
        self.detector: FaultDetector | None = None
        if settings.enabled and model.critic is not None:
            try:
                initial = model_cutoff(model.error_stats, settings.k_sigma)
            except ValueError:
                initial = 1.0
                self.notes.append("the model has no error statistics: the detector starts from a cutoff of 1.0")
            self.detector = FaultDetector(initial, settings)
        self.sensor_check = SensorCheck(settings) if settings.enabled and settings.sensor_check else None
        self.demand_rad_s = np.zeros(3)
        """The demanded body rates low-passed with ``tracking_time_constant_s`` (what the vehicle should fly)."""
        self._outside_n = 0
        self._outside = False

    def _demand(self, t_s, command, pilot_rates_rad_s) -> tuple[np.ndarray, bool]:
        """Body rates the vehicle should be following: the checked command, else the pilot's in a
        rate mode, else zero; and whether anything demands them."""
        if t_s - command.t_s < self.settings.stream_timeout_s:
            return command.body_rates_rad_s, True
        if pilot_rates_rad_s is not None:
            return pilot_rates_rad_s, True
        return np.zeros(3), False

    def sample(self, att: Attitude, armed: bool, command, pilot_rates_rad_s) -> tuple[VehicleState, PendingSample]:
        """``command`` is the filter's latest `Command`; ``pilot_rates_rad_s`` the sticks' demand
        when they fly rates, else None."""
        angles = np.array(att.angles_rad, float)
        body = np.array(att.body_rates_rad_s, float)
        box = self.model.box
        in_box = bool(np.all((angles >= box.lo[:3]) & (angles <= box.hi[:3])))
        demand, commanded = self._demand(att.t_s, command, pilot_rates_rad_s)
        if att.dt_s is not None and att.dt_s > 0:
            tau = self.settings.tracking_time_constant_s
            gain = 1.0 if tau <= 0 else 1.0 - math.exp(-att.dt_s / tau)
            self.demand_rad_s = self.demand_rad_s + gain * (demand - self.demand_rad_s)
        nan3 = np.full(3, math.nan)
        state = VehicleState(att.t_s, att.vehicle_t_s, angles, body, nan3, nan3, nan3, math.nan, math.nan, in_box, armed)
        return state, PendingSample(state, att.dt_s, commanded, self.demand_rad_s)

    def finish(self, pending: PendingSample, armed: bool) -> tuple[VehicleState, list[Event]]:
        """The rest of a sample (module docstring); ``armed`` is the vehicle's state now (the
        detector and sensor check go by the sample's)."""
        state, dt = pending.state, pending.dt_s
        angles, body, t_s = state.angles_rad, state.body_rates_rad_s, state.t_s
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
            err, cutoff, event = self._detect(angles, euler_kf, margin, pending.commanded, pending.demand_rad_s)
            if event == "raised":
                out.append(Event("fault", f"MG FAULT critic err {err:.3f}>{cutoff:.3f}", t_s,
                                 {"err": round(err, 5), "cutoff": round(cutoff, 5)}))
            elif event == "cleared":
                out.append(Event("fault_cleared", "MG fault cleared", t_s, {"cutoff": round(cutoff, 5)}))
        if self.sensor_check is not None and state.armed and dt is not None and np.all(np.isfinite(euler_gyro)):
            diff = np.abs(euler_gyro - euler_kf)
            gap = float(diff.max())
            event = self.sensor_check.update(gap)
            if event == "raised":
                axis = "rpy"[int(np.argmax(diff))]
                out.append(Event("sensor", f"MG FAULT gyro/attitude disagree {axis} {gap:.2f}", t_s,
                                 {"gap_rad_s": round(gap, 4), "cutoff": round(self.sensor_check.cutoff, 4)}))
            elif event == "cleared":
                out.append(Event("sensor_cleared", "MG gyro/attitude agree again", t_s))
        done = replace(state, euler_rates_gyro_rad_s=euler_gyro, euler_rates_kf_rad_s=euler_kf, qois=qois, margin=margin,
                       reward=-abs(margin), fault_err=err, fault_cutoff=cutoff)
        return done, out + self._check_outside(margin, qois, t_s, armed)

    def _detect(self, angles, euler_kf, margin, commanded, demand_rad_s):
        """eq. 16: |r_observed - rbar(a)| against the cutoff, ``a`` as DESIGN.md's fault detection says."""
        if commanded:
            try:
                rates = np.array(body_to_euler_rates(angles[0], angles[1], *demand_rad_s), float)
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
