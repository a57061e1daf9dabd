"""Does the vehicle follow its commands? The gyro one sample ahead of a model of the rate loop.

Over each interval between ATTITUDE samples the rate loop is modelled as a first-order lag per
axis (``detector.rate_time_constants_s``) towards the body rates in force, so the next gyro
reading is predicted from the last one: ``w_hat = w_prev + (d - w_prev)(1 - exp(-dt / tau))``.
The residual ``w - w_hat`` has, with nothing wrong, the gyro noise of both readings and the
model's own error, which is largest where the vehicle is far from its demand (``tau`` known to
``rate_tau_uncertainty``) or the demand changed within the interval. Each axis' standardized
squares are summed over ``tracking_window`` samples, chi-square with that many degrees of
freedom; the largest axis goes to a `mavguard.detector.FaultDetector` floored at the quantile
``1 - tracking_alpha``. A weaker rate loop shows in transients, a lost motor's torque as a steady
offset, extra gyro noise everywhere.

It judges only offboard body-rate commands that were flown (not a fallback's attitude setpoint,
not the pilot's sticks: RC_CHANNELS come at a few Hz, too late for a one-sample prediction).
Pure: numbers in, events out.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from .config import DetectorConfig
from .consistency import chi2_quantile
from .detector import FaultDetector

AXES = ("roll", "pitch", "yaw")


class TrackingCheck:
    """``update(dt_s, demand_before, demand_now, rates_before, rates_now)`` → (statistic, axis, event);
    ``reset()`` when the command is not judged."""

    def __init__(self, settings: DetectorConfig):
        self.settings = settings
        self.tau_s = np.asarray(settings.rate_time_constants_s, float)
        n = settings.tracking_window
        self.threshold = chi2_quantile(1.0 - settings.tracking_alpha, n)
        self.detector = FaultDetector(self.threshold, settings, floor=self.threshold, k_sigma=settings.sensor_k_sigma,
                                      alarm_while_calibrating=False)
        self._z2: deque[np.ndarray] = deque(maxlen=n)

    def reset(self) -> None:
        self._z2.clear()

    def update(self, dt_s, demand_before, demand_now, rates_before, rates_now):
        alpha = -np.expm1(-dt_s / self.tau_s)
        d0, d1 = np.asarray(demand_before, float), np.asarray(demand_now, float)
        w0, w1 = np.asarray(rates_before, float), np.asarray(rates_now, float)
        res = w1 - (w0 + (d0 - w0) * alpha)
        s = self.settings
        var = (s.gyro_noise_rad_s ** 2 * (1.0 + (1.0 - alpha) ** 2) + (s.rate_tau_uncertainty * alpha * np.abs(d0 - w0)) ** 2
               + (alpha * np.abs(d1 - d0)) ** 2)
        self._z2.append(res * res / var)
        if len(self._z2) < self._z2.maxlen:
            return math.nan, None, None
        total = np.sum(self._z2, axis=0)
        axis = int(np.argmax(total))
        stat = float(total[axis])
        return stat, AXES[axis], self.detector.update(stat)
