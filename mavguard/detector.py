"""Fault recognition from the critic's error (paper Section V.B, eq. 16–17).

The system is flagged when the critic error ``err = |r_observed - rbar(a)|`` exceeds a cutoff
(eq. 16). The cutoff starts from the model file's error statistics (the tolerance-weighted mean
error of the training data and its spread, eq. 17, ``d_e = k sigma_err``) and is recalibrated
over the first ``N`` live inputs to ``mean + k sigma`` of their errors, since the live error
level (tracking lag, sensor noise) is not the simulator's. One noisy sample is not a fault:
``debounce`` consecutive exceedances raise it; ``clear_after`` consecutive samples below
``clear_ratio * cutoff`` clear it. Pure: errors in, events out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class DetectorSettings:
    calibration_inputs: int = 300
    """N: live inputs used to recalibrate the cutoff."""
    k_sigma: float = 3.0
    """d_e = k * sigma_err."""
    debounce: int = 3
    """Consecutive exceedances that raise a fault."""
    clear_after: int = 25
    """Consecutive samples below ``clear_ratio * cutoff`` that clear it."""
    clear_ratio: float = 0.8
    alarm_while_calibrating: bool = False
    """Flag faults against the model's cutoff before the recalibration is done (the paper does not)."""
    min_cutoff: float = 0.0
    """Floor of the cutoff (reward units): a quiet calibration never makes it hair-trigger."""

    def __post_init__(self):
        if self.calibration_inputs < 1 or self.debounce < 1 or self.clear_after < 1:
            raise ValueError("calibration_inputs, debounce and clear_after must be >= 1")
        if not (self.k_sigma >= 0 and 0 < self.clear_ratio <= 1 and self.min_cutoff >= 0):
            raise ValueError("k_sigma >= 0, 0 < clear_ratio <= 1 and min_cutoff >= 0 are required")


def model_cutoff(error_stats: dict, k_sigma: float) -> float:
    """The offline cutoff from a model's error statistics: ``mean_weighted_err + k sigma_err``."""
    mean = float(error_stats.get("mean_weighted_err", math.nan))
    sigma = float(error_stats.get("sigma_err", math.nan))
    if not (math.isfinite(mean) and math.isfinite(sigma)):
        raise ValueError("the model's error_stats need finite mean_weighted_err and sigma_err")
    return mean + k_sigma * sigma


class FaultDetector:
    """Feed one error per live input with ``update``; it returns ``"raised"``, ``"cleared"`` or None."""

    def __init__(self, initial_cutoff: float, settings: DetectorSettings = DetectorSettings()):
        if not (initial_cutoff >= 0 and math.isfinite(initial_cutoff)):
            raise ValueError(f"initial cutoff must be finite and >= 0, got {initial_cutoff!r}")
        self.settings = settings
        self.initial_cutoff = float(initial_cutoff)
        self.cutoff_ = max(self.initial_cutoff, settings.min_cutoff)
        self.n_ = 0
        self._mean = 0.0
        self._m2 = 0.0
        self.active_ = False
        self._over = 0
        self._under = 0
        self.last_err_ = math.nan

    @property
    def calibrating(self) -> bool:
        return self.n_ < self.settings.calibration_inputs

    @property
    def cutoff(self) -> float:
        return self.cutoff_

    @property
    def active(self) -> bool:
        return self.active_

    @property
    def calibration(self) -> tuple[float, float, int]:
        """Mean and standard deviation of the errors seen while calibrating, and how many."""
        n = min(self.n_, self.settings.calibration_inputs)
        sd = math.sqrt(self._m2 / (n - 1)) if n > 1 else 0.0
        return self._mean, sd, n

    def update(self, err: float) -> str | None:
        err = float(err)
        if not math.isfinite(err):
            return None
        self.last_err_ = err
        s = self.settings
        if self.calibrating:
            self.n_ += 1
            delta = err - self._mean
            self._mean += delta / self.n_
            self._m2 += delta * (err - self._mean)
            if not self.calibrating:
                mean, sd, _ = self.calibration
                self.cutoff_ = max(mean + s.k_sigma * sd, s.min_cutoff)  # eq. 17 with d_e = k sigma
            elif not s.alarm_while_calibrating:
                return None
        if err > self.cutoff_:  # eq. 16
            self._over += 1
            self._under = 0
            if not self.active_ and self._over >= s.debounce:
                self.active_ = True
                return "raised"
        else:
            self._over = 0
            self._under = self._under + 1 if err < s.clear_ratio * self.cutoff_ else 0
            if self.active_ and self._under >= s.clear_after:
                self.active_ = False
                return "cleared"
        return None
