"""Euler angles and Euler rates from the angle sequence alone: a Kalman filter (filterpy).

One filter over six states ``[phi, phi_dot, theta, theta_dot, psi, psi_dot]``, block-diagonal
per axis: a constant-rate model driven by white angular acceleration, measuring the three
angles. It gives the Euler rates independently of the gyro (the fault detector compares the
two) and smooths the angle noise. The filter holds no clock: every step gets its ``dt_s``.
Yaw is measured modulo 2 pi: the residual is wrapped, the state kept in [-pi, pi).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from .kinematics import wrap_pi

_ANGLE, _RATE = (0, 2, 4), (1, 3, 5)


@dataclass(frozen=True)
class EstimatorSettings:
    angle_noise_rad: float = 0.003
    """Standard deviation of the measured angles (rad)."""
    accel_noise_rad_s2: float = 30.0
    """Spectral density of the angular acceleration that drives the rates ((rad/s^2)^2 s)."""
    initial_rate_std_rad_s: float = 2.0
    """Prior spread of the rates when the filter (re)starts."""
    max_gap_s: float = 0.5
    """A longer gap between samples restarts the filter from the next measurement."""

    def __post_init__(self):
        for name in ("angle_noise_rad", "accel_noise_rad_s2", "initial_rate_std_rad_s", "max_gap_s"):
            if not (getattr(self, name) > 0):
                raise ValueError(f"{name} must be > 0")


class AttitudeEstimator:
    """``reset`` / ``predict(dt_s)`` / ``update(angles)``; ``step`` does the usual pair."""

    def __init__(self, settings: EstimatorSettings = EstimatorSettings()):
        self.settings = settings
        self.kf_ = KalmanFilter(dim_x=6, dim_z=3)
        h = np.zeros((3, 6))
        h[[0, 1, 2], list(_ANGLE)] = 1.0
        self.kf_.H = h
        self.kf_.R = np.eye(3) * settings.angle_noise_rad ** 2
        self.started_ = False
        self._fq: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    @property
    def started(self) -> bool:
        return self.started_

    @property
    def angles(self) -> np.ndarray:
        return self.kf_.x[list(_ANGLE), 0].copy()

    @property
    def rates(self) -> np.ndarray:
        """Estimated Euler rates ``[phi_dot, theta_dot, psi_dot]`` (rad/s)."""
        return self.kf_.x[list(_RATE), 0].copy()

    @property
    def covariance(self) -> np.ndarray:
        return self.kf_.P.copy()

    def reset(self, angles_rad) -> None:
        """Restart at the measured angles with zero rates and the prior spread."""
        z = np.asarray(angles_rad, float).reshape(3)
        x = np.zeros((6, 1))
        x[list(_ANGLE), 0] = z
        x[4, 0] = float(wrap_pi(z[2]))
        self.kf_.x = x
        var = np.empty(6)
        var[list(_ANGLE)] = self.settings.angle_noise_rad ** 2
        var[list(_RATE)] = self.settings.initial_rate_std_rad_s ** 2
        self.kf_.P = np.diag(var)
        self.started_ = True

    def predict(self, dt_s: float) -> None:
        dt = float(dt_s)
        fq = self._fq.get(dt)
        if fq is None:  # telemetry comes at a few distinct intervals (whole ms): build F and Q once for each
            f2 = np.array([[1.0, dt], [0.0, 1.0]])
            q2 = Q_discrete_white_noise(2, dt=dt, var=self.settings.accel_noise_rad_s2)
            fq = np.kron(np.eye(3), f2), np.kron(np.eye(3), q2)
            if len(self._fq) >= 64:
                self._fq.clear()
            self._fq[dt] = fq
        self.kf_.predict(F=fq[0], Q=fq[1])
        self._tidy()

    def update(self, angles_rad) -> None:
        z = np.asarray(angles_rad, float).reshape(3).copy()
        z[2] = self.kf_.x[4, 0] + float(wrap_pi(z[2] - self.kf_.x[4, 0]))  # wrapped yaw residual
        self.kf_.update(z.reshape(3, 1))
        self._tidy()

    def step(self, angles_rad, dt_s: float | None):
        """One sample: restart on the first one or after a gap, else predict then update.

        Returns ``(angles, euler_rates)``.
        """
        angles_rad = np.asarray(angles_rad, float)
        if not np.all(np.isfinite(angles_rad)):
            raise ValueError("angles must be finite")
        if not self.started_ or dt_s is None or not (0.0 < dt_s <= self.settings.max_gap_s):
            self.reset(angles_rad)
        else:
            self.predict(dt_s)
            self.update(angles_rad)
        return self.angles, self.rates

    def _tidy(self) -> None:
        self.kf_.x[4, 0] = float(wrap_pi(self.kf_.x[4, 0]))
        p = self.kf_.P
        self.kf_.P = 0.5 * (p + p.T)
