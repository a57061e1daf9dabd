"""Does the vehicle follow its commands? The gyro one sample ahead of a model of the rate loop.

Over each interval between ATTITUDE samples the rate loop is modelled as a first-order lag per
axis (``detector.rate_time_constants_s``) towards the body rates in force, so the next gyro
reading is predicted from the last one: ``w_hat = w_prev + (d - w_prev)(1 - exp(-dt / tau))``.
The residual ``w - w_hat`` has, with nothing wrong, the gyro noise of both readings and the
model's own error, which is largest where the vehicle is far from its demand (``tau`` known to
``rate_tau_uncertainty``) or the demand changed within the interval: ``demand_span`` is how far
apart the commands that may have been in force over it lie (every one let through since
``command_latency_s`` before the interval: a link and an autopilot loop deliver them late, and
a sender may send several between two samples). Each axis' standardized
squares are summed over ``tracking_window`` samples, chi-square with that many degrees of
freedom; the largest axis goes to a `mavguard.detector.FaultDetector` floored at the quantile
``1 - tracking_alpha``. A weaker rate loop shows in transients, a lost motor's torque as a steady
offset, extra gyro noise everywhere.

A sample judged must have come on time (`TransitDelay`): one the link held back, or one of a
burst, was measured at a time the daemon cannot match to the commands it sent.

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


class TransitDelay:
    """How late each sample arrives: its receive time less its vehicle time, over the least of
    that in the last ``window_s`` (the link's quickest transit counts as none). A window, not
    all time: the vehicle's clock restarts when it reboots."""

    def __init__(self, window_s: float = 5.0):
        self.window_s = window_s
        self._offsets: deque[tuple[float, float]] = deque()
        """(receive time, offset), offsets increasing: the window's least is the first."""

    def update(self, t_s: float, vehicle_t_s: float) -> float:
        offset = t_s - vehicle_t_s
        while self._offsets and self._offsets[-1][1] >= offset:
            self._offsets.pop()
        self._offsets.append((t_s, offset))
        while self._offsets[0][0] < t_s - self.window_s:
            self._offsets.popleft()
        return offset - self._offsets[0][1]


class TrackingCheck:
    """``update(dt_s, demand_before, demand_now, rates_before, rates_now, demand_span=None)`` →
    (statistic, axis, event), ``demand_span`` per axis (default ``|demand_now - demand_before|``);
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

    def update(self, dt_s, demand_before, demand_now, rates_before, rates_now, demand_span=None):
        alpha = -np.expm1(-dt_s / self.tau_s)
        d0, d1 = np.asarray(demand_before, float), np.asarray(demand_now, float)
        w0, w1 = np.asarray(rates_before, float), np.asarray(rates_now, float)
        res = w1 - (w0 + (d0 - w0) * alpha)
        s = self.settings
        var = (s.gyro_noise_rad_s ** 2 * (1.0 + (1.0 - alpha) ** 2) + (s.rate_tau_uncertainty * alpha * np.abs(d0 - w0)) ** 2
               + (alpha * (np.abs(d1 - d0) if demand_span is None else np.asarray(demand_span, float))) ** 2)
        self._z2.append(res * res / var)
        if len(self._z2) < self._z2.maxlen:
            return math.nan, None, None
        total = np.sum(self._z2, axis=0)
        axis = int(np.argmax(total))
        stat = float(total[axis])
        return stat, AXES[axis], self.detector.update(stat)
