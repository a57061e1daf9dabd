"""Euler angles and Euler rates from the angle sequence alone: a Kalman filter (`mavguard.kalman`,
filterpy's arithmetic in numpy).

One filter over six states ``[phi, phi_dot, theta, theta_dot, psi, psi_dot]``, block-diagonal
per axis: a constant-rate model driven by white angular acceleration, measuring the three
angles. It gives the Euler rates independently of the gyro (the fault detector compares the
two) and smooths the angle noise. Its settings are `EstimatorConfig`. The filter holds no clock:
every step gets its ``dt_s``.

Through the wraps and the singularity:
- roll and yaw are measured modulo 2 pi: their residuals are wrapped, their states kept in [-pi, pi);
- pitch cannot pass ±pi/2 in Euler angles: the same rotation is also ``(phi + pi, ±pi - theta,
  psi + pi)``, and when the vehicle goes over the top the reported angles jump to that other
  branch. The filter measures whichever branch lies nearer its prediction, so it keeps tracking
  an unfolded pitch beyond ±pi/2 instead of seeing a jump; `angles` and `rates` are reported on
  the standard branch (pitch in [-pi/2, pi/2]);
- near ±pi/2 the Euler rates themselves are unbounded (``psi_dot = (q sin phi + r cos phi) / cos
  theta``): while ``|pitch| > singular_pitch_rad`` the filter says so (`singular`) and nothing
  should be judged from its rates (the filter runs on: on the unfolded branch a pitch loop's
  rates stay smooth).

``unwrap: false`` wraps the yaw residual only, as the filter did before it handled the other
two; a roll through ±pi then looks like a jump of 2 pi. It is there to replay decision logs
recorded with that filter (``tests/golden_decisions.py``), not for flying.

The per-sample bookkeeping around the filter (branches, wraps, the reported angles) is done on
Python floats: the same IEEE operations in the same order as numpy's on 3-vectors (``%``, ``+``,
a left-to-right sum of three squares), at a fraction of the cost of 0-d arrays.
"""

from __future__ import annotations

import math

import numpy as np

from .config import EstimatorConfig
from .kalman import KalmanFilter, q_discrete_white_noise_2
from .kinematics import wrap_pi, wrap_pi_float as _wrap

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
        self._singular = False
        self._fq: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    @property
    def started(self) -> bool:
        return self._started

    @property
    def folded(self) -> bool:
        """The state's pitch is beyond ±pi/2 (the vehicle is over the top of a loop)."""
        return abs(float(self._kf.x[2, 0])) > 0.5 * math.pi

    @property
    def singular(self) -> bool:
        """The latest pitch is within the band where Euler rates cannot be judged."""
        return self._singular

    @property
    def angles(self) -> np.ndarray:
        """Estimated ``[phi, theta, psi]`` (rad), pitch in [-pi/2, pi/2]."""
        x = self._kf.x
        a0, a1, a2 = float(x[0, 0]), float(x[2, 0]), float(x[4, 0])
        if abs(a1) > 0.5 * math.pi:  # folded: the same rotation on the standard branch
            a0, a1, a2 = _wrap(a0 + math.pi), math.copysign(math.pi, a1) - a1, _wrap(a2 + math.pi)
        return np.array([a0, a1, a2])

    @property
    def rates(self) -> np.ndarray:
        """Estimated Euler rates ``[phi_dot, theta_dot, psi_dot]`` (rad/s) of the standard branch."""
        x = self._kf.x
        r = np.array([x[1, 0], x[3, 0], x[5, 0]])
        if abs(float(x[2, 0])) > 0.5 * math.pi:
            r[1] = -r[1]
        return r

    @property
    def rate_variances(self) -> np.ndarray:
        """Variances of the estimated Euler rates (rad^2/s^2)."""
        p = self._kf.P
        return np.array([p[1, 1], p[3, 3], p[5, 5]])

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
        self._singular = abs(z[1]) > self.settings.singular_pitch_rad

    def predict(self, dt_s: float) -> None:
        dt = float(dt_s)
        fq = self._fq.get(dt)
        if fq is None:  # telemetry comes at a few distinct intervals (whole ms): build F and Q once for each
            f2 = np.array([[1.0, dt], [0.0, 1.0]])
            q2 = q_discrete_white_noise_2(dt, self.settings.accel_psd_rad2_s3)
            fq = np.kron(np.eye(3), f2), np.kron(np.eye(3), q2)
            if len(self._fq) >= 64:
                self._fq.clear()
            self._fq[dt] = fq
        self._kf.predict(F=fq[0], Q=fq[1])
        self._tidy()

    def update(self, angles_rad) -> None:
        z0, z1, z2 = np.asarray(angles_rad, float).reshape(3).tolist()
        x = self._kf.x
        pred = float(x[0, 0]), float(x[2, 0]), float(x[4, 0])
        if self.settings.unwrap:
            near = self._near(z0, z1, z2, pred)
            far = self._near(z0 + math.pi, math.copysign(math.pi, z1) - z1, z2 + math.pi, pred)  # the same rotation
            if _dist2(far, pred) < _dist2(near, pred):
                near = far  # over the top: measure the unfolded branch
            z0, z1, z2 = near
        else:
            z2 = pred[2] + _wrap(z2 - pred[2])
        self._singular = abs(angles_rad[1]) > self.settings.singular_pitch_rad
        self._kf.update(np.array([[z0], [z1], [z2]]))
        self._tidy()

    @staticmethod
    def _near(z0: float, z1: float, z2: float, pred) -> tuple[float, float, float]:
        """``z`` moved by whole turns to within pi of the prediction (wrapped residuals); roll and
        pitch already within pi are left exactly as they are."""
        if abs(z0 - pred[0]) > math.pi:
            z0 = pred[0] + _wrap(z0 - pred[0])
        if abs(z1 - pred[1]) > math.pi:
            z1 = pred[1] + _wrap(z1 - pred[1])
        return z0, z1, pred[2] + _wrap(z2 - pred[2])

    def step(self, angles_rad, dt_s: float | None):
        """One sample: restart on the first one or after a gap, else predict then update.

        Returns ``(angles, euler_rates)``.
        """
        angles_rad = np.asarray(angles_rad, float)
        if not all(map(math.isfinite, angles_rad.ravel().tolist())):
            raise ValueError("angles must be finite")
        if not self._started or dt_s is None or not (0.0 < dt_s <= self.settings.max_gap_s):
            self.reset(angles_rad)
        else:
            self.predict(dt_s)
            self.update(angles_rad)
        return self.angles, self.rates

    def _tidy(self) -> None:
        x = self._kf.x
        if self.settings.unwrap:  # roll and the unfolded pitch: a whole turn is the same attitude
            roll, pitch = float(x[0, 0]), float(x[2, 0])
            if not -math.pi <= roll < math.pi:
                x[0, 0] = _wrap(roll)
            if not -math.pi <= pitch < math.pi:
                x[2, 0] = _wrap(pitch)
        x[4, 0] = _wrap(float(x[4, 0]))
        p = self._kf.P
        self._kf.P = 0.5 * (p + p.T)


def _dist2(a, b) -> float:
    """``np.sum((a - b) ** 2)`` of two 3-vectors: squares summed left to right, as numpy does for three."""
    d0, d1, d2 = a[0] - b[0], a[1] - b[1], a[2] - b[2]
    return d0 * d0 + d1 * d1 + d2 * d2
