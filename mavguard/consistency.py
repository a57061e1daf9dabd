"""The gyro against the attitude: does integrating the gyro carry one measured attitude to the next?

`GyroAttitudeCheck`: each ATTITUDE sample's measured attitude ``q_k`` (a quaternion of its Euler
angles) is compared with the attitude ``window_s`` earlier, ``q_j``, carried forward by the
gyro's body rates (trapezoidal rates, exact rotation per interval). The innovation is the small
rotation between the two, in the body frame at ``k`` (rad):
``nu = 2 vec(q_hat_k^-1 q_k)``, ``q_hat_k = q_j prod exp(w dt / 2)``. Its covariance, under no
fault:

- the angle noise of both samples, mapped from Euler angles to body rotations
  (``sigma_a^2 E E^T``, ``E`` the Euler-rate-to-body-rate matrix, the earlier one rotated into
  the current body frame);
- the gyro noise integrated over the window (``sigma_g^2 sum dt^2``);
- the trapezoidal rule's own error where the rates bend (``(sum dt |d2w| / 6)^2``) and the
  timestamps' resolution (``(|w| dt_res)^2`` at each end).

The normalized innovation squared ``NIS = nu^T S^-1 nu`` is chi-square with 3 degrees of freedom
when nothing is wrong, whatever the manoeuvre (the rates enter only through the integration), and
nothing here is singular: quaternions have no gimbal lock. Several windows run side by side (a
short one reacts fast to a large fault, a long one sees a small bias or drift); the largest NIS
over them goes to a `mavguard.detector.FaultDetector` whose floor is the chi-square quantile
``1 - nis_alpha``. The axis named is the body axis with the largest standardized innovation.

`FrozenCheck`: a real sensor's noise never repeats a float exactly; ``frozen_samples`` identical
readings in a row on any axis of the gyro or the attitude is a stuck sensor (a noiseless
simulator would trip it too: set ``frozen_samples: 0`` there).

Pure: samples in, NIS and events out; time is the vehicle's, from the samples.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from .config import DetectorConfig
from .detector import FaultDetector
from .quantiles import chi2_quantile  # noqa: F401  (tracking and training/fig15.py import it from here)

AXES = ("roll", "pitch", "yaw")
FROZEN_CHANNELS = ("roll", "pitch", "yaw", "p", "q", "r")
_EYE3 = np.eye(3)
_EYE3.flags.writeable = False


def quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of ZYX Euler angles (rad), body to world."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def quat_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def quat_conj(a):
    return (a[0], -a[1], -a[2], -a[3])


def quat_exp(w_rad_s, dt_s: float):
    """The rotation of body rates ``w`` held for ``dt_s``."""
    p, q, r = w_rad_s
    norm = math.sqrt(p * p + q * q + r * r)
    if norm * dt_s < 1e-12:
        return (1.0, 0.5 * p * dt_s, 0.5 * q * dt_s, 0.5 * r * dt_s)
    s = math.sin(0.5 * norm * dt_s) / norm
    return (math.cos(0.5 * norm * dt_s), p * s, q * s, r * s)


def rotation_vector(qq) -> np.ndarray:
    """The small rotation of a quaternion (rad), ``2 vec(q)`` with ``w >= 0``."""
    return np.array(_rotation_vector(qq))


def _rotation_vector(qq) -> tuple[float, float, float]:
    f = 2.0 if qq[0] >= 0 else -2.0  # 2.0 * sign, as numpy took it before the vector
    return f * qq[1], f * qq[2], f * qq[3]


def rotation_matrix(qq) -> np.ndarray:
    return np.array(_rotation_entries(qq)).reshape(3, 3)


def _rotation_entries(qq) -> tuple:
    """`rotation_matrix`'s nine entries, row by row, as floats."""
    w, x, y, z = qq
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


def euler_jacobian(roll: float, pitch: float) -> np.ndarray:
    """``E``: body rotation (rad) of small Euler-angle changes (rad), ``d_body = E d_euler``."""
    sr, cr, sp, cp = math.sin(roll), math.cos(roll), math.sin(pitch), math.cos(pitch)
    return np.array([[1.0, 0.0, -sp], [0.0, cr, sr * cp], [0.0, -sr, cr * cp]])


class _Sample:
    __slots__ = ("t_s", "q", "w", "gyro_q", "ee", "var_gyro", "bend")

    def __init__(self, t_s, q, w, gyro_q, ee, var_gyro, bend):
        self.t_s, self.q, self.w, self.gyro_q, self.ee = t_s, q, w, gyro_q, ee
        self.var_gyro, self.bend = var_gyro, bend
        """``gyro_q``: the gyro integrated since the start; ``var_gyro`` and ``bend``: running sums
        of the gyro noise variance and of the integration error bound since the start."""


class GyroAttitudeCheck:
    """``update(t_s, angles_rad, body_rates_rad_s)`` → (NIS, axis, event) on the vehicle's clock;
    ``reset()`` after a gap. Settings: `DetectorConfig` (``nis_*``, ``gyro_noise_rad_s``) and
    the attitude noise ``angle_noise_rad``."""

    def __init__(self, settings: DetectorConfig, angle_noise_rad: float):
        self.settings = settings
        self.var_angle = angle_noise_rad ** 2
        self.var_gyro = settings.gyro_noise_rad_s ** 2
        self.windows_s = tuple(sorted(settings.nis_windows_s))
        self.threshold = chi2_quantile(1.0 - settings.nis_alpha)
        self.detector = FaultDetector(self.threshold, settings, floor=self.threshold, k_sigma=settings.sensor_k_sigma,
                                      alarm_while_calibrating=False)
        self._samples: deque[_Sample] = deque()
        self.last_nis = math.nan

    def reset(self) -> None:
        self._samples.clear()

    def update(self, t_s: float, angles_rad, body_rates_rad_s, max_gap_s: float = 0.5):
        pairs = self.advance(t_s, angles_rad, body_rates_rad_s, max_gap_s)
        return self.judge(self.nis_rows([pairs])[0])

    def advance(self, t_s: float, angles_rad, body_rates_rad_s, max_gap_s: float = 0.5):
        """The sample taken in (the gyro integrated to it): the ``(old, cur)`` pairs whose NIS it
        is judged by, one per window that reaches back far enough; None for a first sample."""
        roll, pitch, yaw = np.asarray(angles_rad, float).tolist()
        w = tuple(np.asarray(body_rates_rad_s, float).tolist())
        if self._samples and not (0.0 < t_s - self._samples[-1].t_s <= max_gap_s):
            self.reset()
        q = quat_from_euler(roll, pitch, yaw)
        ee = euler_jacobian(roll, pitch)
        ee = ee @ ee.T
        if not self._samples:
            self._samples.append(_Sample(t_s, q, w, (1.0, 0.0, 0.0, 0.0), ee, 0.0, 0.0))
            return None
        prev = self._samples[-1]
        dt = t_s - prev.t_s
        pw = prev.w
        mean_w = (0.5 * (pw[0] + w[0]), 0.5 * (pw[1] + w[1]), 0.5 * (pw[2] + w[2]))
        g0, g1, g2, g3 = quat_mul(prev.gyro_q, quat_exp(mean_w, dt))
        n = math.sqrt(sum((g0 * g0, g1 * g1, g2 * g2, g3 * g3)))  # sum(), as before: from 3.12 it compensates
        gyro_q = (g0 / n, g1 / n, g2 / n, g3 / n)
        bend = 0.0
        if len(self._samples) >= 2:  # second difference of the rates: where the trapezoid is off
            bw = self._samples[-2].w
            bend = dt / 6.0 * math.sqrt(sum(((w[0] - 2 * pw[0] + bw[0]) ** 2, (w[1] - 2 * pw[1] + bw[1]) ** 2,
                                             (w[2] - 2 * pw[2] + bw[2]) ** 2)))
        cur = _Sample(t_s, q, w, gyro_q, ee, prev.var_gyro + self.var_gyro * dt * dt, prev.bend + bend)
        self._samples.append(cur)
        while len(self._samples) > 2 and t_s - self._samples[1].t_s >= self.windows_s[-1]:
            self._samples.popleft()
        pairs = []
        for window in self.windows_s:
            old = self._oldest_within(t_s, window)
            if old is not None:
                pairs.append((old, cur))
        return pairs

    def judge(self, results):
        """(NIS, axis, event) of a sample from its windows' ``(NIS, axis)`` (None: a first sample)."""
        if results is None:
            return math.nan, None, None
        nis, axis = math.nan, None
        for value, ax in results:
            if not (value <= nis):  # the larger (NaN loses)
                nis, axis = value, ax
        self.last_nis = nis
        if not math.isfinite(nis):
            return nis, None, None
        return nis, axis, self.detector.update(nis)

    def _oldest_within(self, t_s, window):
        """The earliest kept sample at most ``window`` old, if it spans at least half of it."""
        for s in self._samples:
            if t_s - s.t_s <= window + 1e-9:
                return s if t_s - s.t_s >= 0.5 * window else None
        return None

    def nis_rows(self, samples) -> list:
        """Per sample, None (``advance`` found a first sample) or its pairs' ``(NIS, axis)``: every
        pair of the batch in one stacked product and solve, each 3x3 its own BLAS/LAPACK call as
        alone (the same bits); the innovation's quadratic form a stacked 1x3 by 3x1 product (a dot,
        as ``nu @ sol`` of one pair)."""
        flat = [pair for pairs in samples if pairs for pair in pairs]
        if not flat:
            return [None if pairs is None else [] for pairs in samples]
        res, nus, rots, extras = self.settings.nis_time_resolution_s, [], [], []
        for old, cur in flat:
            rel = quat_mul(quat_conj(old.gyro_q), cur.gyro_q)  # the gyro's rotation from old to cur
            q_hat = quat_mul(old.q, rel)
            nus.append(_rotation_vector(quat_mul(quat_conj(q_hat), cur.q)))
            rots.append(_rotation_entries(rel))
            extra = (cur.var_gyro - old.var_gyro) + (cur.bend - old.bend) ** 2
            extra += (res * (math.hypot(*cur.w) + math.hypot(*old.w))) ** 2
            extras.append(extra)
        nu, m = np.array(nus), np.array(rots).reshape(-1, 3, 3)
        r = np.swapaxes(m, 1, 2)  # old body frame to the current one
        cov = self.var_angle * (np.array([c.ee for _, c in flat]) + r @ np.array([o.ee for o, _ in flat]) @ m)
        cov = cov + np.array(extras)[:, None, None] * _EYE3
        try:
            values = (nu[:, None, :] @ np.linalg.solve(cov, nu[:, :, None]))[:, 0, 0].tolist()
        except np.linalg.LinAlgError:  # one singular: each on its own, as alone
            values = [_quadratic(c, v) for c, v in zip(cov, nu)]
        z = nu / np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
        axes = np.argmax(np.abs(z), axis=1).tolist()
        out, k = [], 0
        for pairs in samples:
            if pairs is None:
                out.append(None)
                continue
            got = []
            for _ in pairs:
                got.append((math.nan, None) if values[k] is None else (values[k], AXES[axes[k]]))
                k += 1
            out.append(got)
        return out


def _quadratic(cov, nu):
    """``nu^T cov^-1 nu`` of one pair, None if ``cov`` is singular."""
    try:
        return float(nu @ np.linalg.solve(cov, nu))
    except np.linalg.LinAlgError:
        return None


def first_argmax(values) -> int:
    """``np.argmax`` of a few floats: the first largest, or the first NaN (the checks' axes, on floats)."""
    best = 0
    for i, v in enumerate(values):
        if v != v:
            return i
        if v > values[best]:
            best = i
    return best


class FrozenCheck:
    """``update(values)`` with the six readings ``[roll, pitch, yaw, p, q, r]`` → (channel, event):
    ``"raised"`` when one has repeated exactly ``frozen_samples`` times in a row, ``"cleared"``
    after ``clear_after`` samples with none frozen."""

    def __init__(self, settings: DetectorConfig):
        self.settings = settings
        self._last: tuple[float, ...] | None = None
        self._same = [0] * 6
        self._active = False
        self._fresh = 0

    @property
    def active(self) -> bool:
        return self._active

    def update(self, values) -> tuple[str | None, str | None]:
        values = tuple(float(v) for v in values)
        n = self.settings.frozen_samples
        if n <= 0:
            return None, None
        if self._last is not None:
            self._same = [s + 1 if v == old else 0 for s, v, old in zip(self._same, values, self._last)]
        self._last = values
        same = self._same
        worst = max(range(len(same)), key=same.__getitem__)  # np.argmax's: the first largest
        frozen = self._same[worst] + 1 >= n
        if frozen:
            self._fresh = 0
            if not self._active:
                self._active = True
                return FROZEN_CHANNELS[worst], "raised"
        elif self._active:
            self._fresh += 1
            if self._fresh >= self.settings.clear_after:
                self._active = False
                return None, "cleared"
        return None, None
