"""Fault recognition from the critic's error (paper Section V.B, eq. 16–17), and the sensor check.

The system is flagged when the critic error ``err = |r_observed - rbar(a)|`` exceeds a cutoff
(eq. 16). The cutoff starts from the model file's error statistics (the tolerance-weighted mean
error of the training data and its spread, eq. 17, ``d_e = k sigma_err``) and is recalibrated
over the first ``N`` live inputs to ``mean + k sigma`` of their errors, since the live error
level (tracking lag, sensor noise) is not the simulator's. One noisy sample is not a fault:
``debounce`` consecutive exceedances raise it; ``clear_after`` consecutive samples below
``clear_ratio * cutoff`` clear it. `SensorCheck` runs the same calibration and debounce on the
disagreement of the gyro's and the Kalman filter's Euler rates (rad/s), with its own ``k`` and
floor. Both take `DetectorConfig` as their settings. Pure: errors in, events out.
"""

from __future__ import annotations

import math

from .config import DetectorConfig


def model_cutoff(error_stats: dict, k_sigma: float) -> float:
    """The offline cutoff from a model's error statistics: ``mean_weighted_err + k sigma_err``."""
    mean = float(error_stats.get("mean_weighted_err", math.nan))
    sigma = float(error_stats.get("sigma_err", math.nan))
    if not (math.isfinite(mean) and math.isfinite(sigma)):
        raise ValueError("the model's error_stats need finite mean_weighted_err and sigma_err")
    return mean + k_sigma * sigma


class FaultDetector:
    """eq. 16–17 on the critic's error (reward units). Feed one error per live input with
    ``update``; it returns ``"raised"``, ``"cleared"`` or None."""

    def __init__(self, initial_cutoff: float, settings: DetectorConfig = DetectorConfig(), *, floor: float | None = None,
                 k_sigma: float | None = None, alarm_while_calibrating: bool | None = None):
        if not (initial_cutoff >= 0 and math.isfinite(initial_cutoff)):
            raise ValueError(f"initial cutoff must be finite and >= 0, got {initial_cutoff!r}")
        self.settings = settings
        self._floor = settings.min_cutoff_reward if floor is None else float(floor)
        self._k_sigma = settings.k_sigma if k_sigma is None else float(k_sigma)
        self._eager = settings.alarm_while_calibrating if alarm_while_calibrating is None else bool(alarm_while_calibrating)
        self.initial_cutoff = float(initial_cutoff)
        self._cutoff = max(self.initial_cutoff, self.floor)
        self._n = 0
        self._mean = 0.0
        self._m2 = 0.0
        self._active = False
        self._over = 0
        self._under = 0

    @property
    def k_sigma(self) -> float:
        """k of the recalibrated cutoff ``mean + k sigma``."""
        return self._k_sigma

    @property
    def floor(self) -> float:
        """The cutoff never goes below this (the unit of the errors fed in)."""
        return self._floor

    @property
    def alarm_while_calibrating(self) -> bool:
        return self._eager

    @property
    def calibrating(self) -> bool:
        return self._n < self.settings.calibration_inputs

    @property
    def cutoff(self) -> float:
        return self._cutoff

    @property
    def active(self) -> bool:
        return self._active

    @property
    def calibration(self) -> tuple[float, float, int]:
        """Mean and standard deviation of the errors seen while calibrating, and how many."""
        n = min(self._n, self.settings.calibration_inputs)
        sd = math.sqrt(self._m2 / (n - 1)) if n > 1 else 0.0
        return self._mean, sd, n

    def update(self, err: float) -> str | None:
        err = float(err)
        if not math.isfinite(err):
            return None
        s = self.settings
        if self.calibrating:
            self._n += 1
            delta = err - self._mean
            self._mean += delta / self._n
            self._m2 += delta * (err - self._mean)
            if not self.calibrating:
                mean, sd, _ = self.calibration
                self._cutoff = max(mean + self.k_sigma * sd, self.floor)  # eq. 17 with d_e = k sigma
            elif not self.alarm_while_calibrating:
                return None
        if err > self._cutoff:  # eq. 16
            self._over += 1
            self._under = 0
            if not self._active and self._over >= s.debounce:
                self._active = True
                return "raised"
        else:
            self._over = 0
            self._under = self._under + 1 if err < s.clear_ratio * self._cutoff else 0
            if self._active and self._under >= s.clear_after:
                self._active = False
                return "cleared"
        return None


class SensorCheck(FaultDetector):
    """The gyro against the attitude sequence (not in the paper): the largest per-axis gap between
    the gyro's Euler rates and the Kalman filter's (rad/s), calibrated and debounced as
    `FaultDetector`, with ``sensor_k_sigma`` and the floor ``sensor_min_cutoff_rad_s`` it starts
    from; it never alarms while calibrating."""

    def __init__(self, settings: DetectorConfig = DetectorConfig()):
        super().__init__(settings.sensor_min_cutoff_rad_s, settings)

    @property
    def k_sigma(self) -> float:
        return self.settings.sensor_k_sigma

    @property
    def floor(self) -> float:
        return self.settings.sensor_min_cutoff_rad_s

    @property
    def alarm_while_calibrating(self) -> bool:
        return False
