"""Euler angles and Euler rates from the angle sequence alone: a Kalman filter (filterpy).

One filter over six states ``[phi, phi_dot, theta, theta_dot, psi, psi_dot]``, block-diagonal
per axis: a constant-rate model driven by white angular acceleration, measuring the three
angles. It gives the Euler rates independently of the gyro (the fault detector compares the
two) and smooths the angle noise. Its settings are `EstimatorConfig`. The filter holds no clock:
every step gets its ``dt_s``. Yaw is measured modulo 2 pi: the residual is wrapped, the state kept in [-pi, pi).
"""

from __future__ import annotations

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from .config import EstimatorConfig
from .kinematics import wrap_pi

_ANGLE, _RATE = (0, 2, 4), (1, 3, 5)


class AttitudeEstimator:
    """``reset`` / ``predict(dt_s)`` / ``update(angles)``; ``step`` does the usual pair."""

    def __init__(self, settings: EstimatorConfig = EstimatorConfig()):
        self.settings = settings
        self._kf = KalmanFilter(dim_x=6, dim_z=3)
        h = np.zeros((3, 6))
        h[[0, 1, 2], list(_ANGLE)] = 1.0
        self._kf.H = h
        self._kf.R = np.eye(3) * settings.angle_noise_rad ** 2
        self._started = False
        self._fq: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    @property
    def started(self) -> bool:
        return self._started

    @property
    def angles(self) -> np.ndarray:
        return self._kf.x[list(_ANGLE), 0].copy()

    @property
    def rates(self) -> np.ndarray:
        """Estimated Euler rates ``[phi_dot, theta_dot, psi_dot]`` (rad/s)."""
        return self._kf.x[list(_RATE), 0].copy()

    @property
    def covariance(self) -> np.ndarray:
        return self._kf.P.copy()

    def reset(self, angles_rad) -> None:
        """Restart at the measured angles with zero rates and the prior spread."""
        z = np.asarray(angles_rad, float).reshape(3)
        x = np.zeros((6, 1))
        x[list(_ANGLE), 0] = z
        x[4, 0] = float(wrap_pi(z[2]))
        self._kf.x = x
        var = np.empty(6)
        var[list(_ANGLE)] = self.settings.angle_noise_rad ** 2
        var[list(_RATE)] = self.settings.initial_rate_std_rad_s ** 2
        self._kf.P = np.diag(var)
        self._started = True

    def predict(self, dt_s: float) -> None:
        dt = float(dt_s)
        fq = self._fq.get(dt)
        if fq is None:  # telemetry comes at a few distinct intervals (whole ms): build F and Q once for each
            f2 = np.array([[1.0, dt], [0.0, 1.0]])
            q2 = Q_discrete_white_noise(2, dt=dt, var=self.settings.accel_psd_rad2_s3)
            fq = np.kron(np.eye(3), f2), np.kron(np.eye(3), q2)
            if len(self._fq) >= 64:
                self._fq.clear()
            self._fq[dt] = fq
        self._kf.predict(F=fq[0], Q=fq[1])
        self._tidy()

    def update(self, angles_rad) -> None:
        z = np.asarray(angles_rad, float).reshape(3).copy()
        z[2] = self._kf.x[4, 0] + float(wrap_pi(z[2] - self._kf.x[4, 0]))  # wrapped yaw residual
        self._kf.update(z.reshape(3, 1))
        self._tidy()

    def step(self, angles_rad, dt_s: float | None):
        """One sample: restart on the first one or after a gap, else predict then update.

        Returns ``(angles, euler_rates)``.
        """
        angles_rad = np.asarray(angles_rad, float)
        if not np.all(np.isfinite(angles_rad)):
            raise ValueError("angles must be finite")
        if not self._started or dt_s is None or not (0.0 < dt_s <= self.settings.max_gap_s):
            self.reset(angles_rad)
        else:
            self.predict(dt_s)
            self.update(angles_rad)
        return self.angles, self.rates

    def _tidy(self) -> None:
        self._kf.x[4, 0] = float(wrap_pi(self._kf.x[4, 0]))
        p = self._kf.P
        self._kf.P = 0.5 * (p + p.T)
