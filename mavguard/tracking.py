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
offset, extra gyro noise everywhere. Beside it, over the same intervals, `GainCheck` fits the
loop's gain: a loop that lost most of its gain leaves each one-sample residual only a little
over its expected size, but its fitted gain plainly low, wherever the commands change.

A sample judged must have come on time (`TransitDelay`): one the link held back, or one of a
burst, was measured at a time the daemon cannot match to the commands it sent.

It judges only offboard body-rate commands that were flown (not a fallback's attitude setpoint,
not the pilot's sticks: RC_CHANNELS come at a few Hz, too late for a one-sample prediction).
Pure: numbers in, events out.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np

from .config import DetectorConfig
from .consistency import chi2_quantile, first_argmax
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


class GainFit(NamedTuple):
    """`GainCheck.update`'s result: the statistic, the axis it names, the event, that axis' gain."""

    stat: float
    axis: str | None
    event: str | None
    gain: float


NO_FIT = GainFit(math.nan, None, None, math.nan)
JUMP_SIGMAS = 6.0
"""`GainCheck`: a gyro step beyond the quickest plausible loop's by this many standard deviations restarts the fit."""


class TrackingCheck:
    """``update(dt_s, demand_before, demand_now, rates_before, rates_now, demand_span=None)`` →
    (statistic, axis, event, `GainFit`), ``demand_span`` per axis (default ``|demand_now -
    demand_before|``), the `GainFit` of `GainCheck` over the same intervals (``NO_FIT`` without
    ``gain_check``); ``reset()`` when the command is not judged."""

    def __init__(self, settings: DetectorConfig):
        self.settings = settings
        self.tau_s = np.asarray(settings.rate_time_constants_s, float)
        n = settings.tracking_window
        self.threshold = chi2_quantile(1.0 - settings.tracking_alpha, n)
        self.detector = FaultDetector(self.threshold, settings, floor=self.threshold, k_sigma=settings.sensor_k_sigma,
                                      alarm_while_calibrating=False)
        self._z2 = np.empty((2 * n, 3))
        """The window's standardized squares, each row stored twice (at ``i`` and ``i + n``) so that
        the last ``n``, oldest first, are one contiguous slice: summed as the stacked rows would be."""
        self._count = 0
        self._next = 0
        self.gain = GainCheck(settings) if settings.gain_check else None
        """The rate loop's gain fitted over the same intervals (`GainCheck`), reset with this check."""

    def reset(self) -> None:
        self._count = self._next = 0
        if self.gain is not None:
            self.gain.reset()

    def update(self, dt_s, demand_before, demand_now, rates_before, rates_now, demand_span=None):
        fit = NO_FIT if self.gain is None else self.gain.update(dt_s, demand_before, rates_before, rates_now, demand_span)
        return self._update(dt_s, demand_before, demand_now, rates_before, rates_now, demand_span) + (fit,)

    def _update(self, dt_s, demand_before, demand_now, rates_before, rates_now, demand_span):
        # per axis on Python floats, numpy's operations in its order (``** 2`` is ``x * x``), as `GainCheck`
        alpha = (-np.expm1(-dt_s / self.tau_s)).tolist()
        d0, d1 = np.asarray(demand_before, float).tolist(), np.asarray(demand_now, float).tolist()
        w0, w1 = np.asarray(rates_before, float).tolist(), np.asarray(rates_now, float).tolist()
        span = None if demand_span is None else np.asarray(demand_span, float).tolist()
        s = self.settings
        noise2, tau_unc, z2 = s.gyro_noise_rad_s ** 2, s.rate_tau_uncertainty, []
        for j, a in enumerate(alpha):
            res = w1[j] - (w0[j] + (d0[j] - w0[j]) * a)
            one_minus, lag = 1.0 - a, tau_unc * a * abs(d0[j] - w0[j])
            moved = a * (abs(d1[j] - d0[j]) if span is None else span[j])
            var = noise2 * (1.0 + one_minus * one_minus) + lag * lag + moved * moved
            z2.append(res * res / var)
        n, i = self._z2.shape[0] // 2, self._next
        self._z2[i] = self._z2[i + n] = z2
        self._next, self._count = (i + 1) % n, min(self._count + 1, n)
        if self._count < n:
            return math.nan, None, None
        total = np.sum(self._z2[self._next:self._next + n], axis=0)
        axis = int(np.argmax(total))
        stat = float(total[axis])
        return stat, AXES[axis], self.detector.update(stat)


class GainCheck:
    """Is the rate loop as quick as modelled? Its gain relative to the model's, fitted over a window.

    Per axis and interval the model's step is ``u = (d_prev - w_prev)(1 - exp(-dt / tau))`` and the
    gyro's ``y = w - w_prev``; with the loop's gain ``g`` times the model's, ``y = g u + c + e``
    (``c`` absorbs a steady offset: a bias, a lost motor's torque, which `TrackingCheck` sees). Least
    squares of ``y`` on ``u`` would be biased: ``u`` and ``y`` share ``w_prev``'s noise, which in a
    hover pulls the fit towards ``1 / (1 - exp(-dt / tau))``, about 5. So an instrumental variable
    (weighted, with the intercept): ``z = d_prev - w_before``, the gap to the reading before
    ``w_prev``, whose noise ``e`` does not hold. Over the last ``gain_window`` intervals, with weights
    ``1 / var(e)`` (the gyro noise of both readings, and ``(u's step) * demand_span`` where the
    command changed within the interval, as in `TrackingCheck`) and ``S_ab`` the weighted centred
    cross sums: ``g_hat = S_zy / S_zu``, standard error ``se = sqrt(S_zz) / |S_zu|``. The statistic
    ``(gain_min - g_hat) / se`` (the Anderson-Rubin form: N(0, 1) at ``g = gain_min`` however weak
    the instrument) is the evidence, in standard errors, that the loop is slower than ``gain_min``
    of the model (well outside the time constants' ``rate_tau_uncertainty``); its cutoff the
    one-sided normal ``1 - gain_alpha`` quantile, debounced as every check. ``se`` is small only
    where the demand moves away from the rates: a slow loop is visible whenever the commands
    change and invisible in a steady hover (the statistic then stays near or below zero). A gyro
    step larger than a loop ``1 / gain_min`` times the model's could make towards the demands in
    force (beyond ``JUMP_SIGMAS`` of noise) is no rate loop's: the fit starts afresh after it. Our
    addition, not in the paper. Pure: numbers in, events out.
    """

    def __init__(self, settings: DetectorConfig):
        from .quantiles import normal_quantile

        self.settings = settings
        self.tau_s = np.asarray(settings.rate_time_constants_s, float)
        self.threshold = normal_quantile(1.0 - settings.gain_alpha)
        self.detector = FaultDetector(self.threshold, settings, floor=self.threshold, k_sigma=0.0, alarm_while_calibrating=True)
        n = settings.gain_window
        self._terms = np.empty((2 * n, 7, 3))
        """The window's weighted terms, each row stored twice (at ``i`` and ``i + n``) so that the
        last ``n``, oldest first, are one contiguous slice: summed in the order a list of them would be."""
        self._count = 0
        self._next = 0
        self._before: np.ndarray | None = None
        self.gain = np.full(3, math.nan)
        """The latest fit's ``g_hat`` per axis."""

    def reset(self) -> None:
        self._count = self._next = 0
        self._before = None

    def update(self, dt_s, demand_before, rates_before, rates_now, demand_span=None) -> GainFit:
        """``demand_span`` per axis (default none)."""
        # per axis on Python floats: the same IEEE operations, in numpy's order, as on 3-vectors (whose
        # per-call cost was most of this check's); exp(-dt / tau) - 1 by numpy's expm1 as before
        alpha = (-np.expm1(-dt_s / self.tau_s)).tolist()
        d0, w0 = np.asarray(demand_before, float).tolist(), np.asarray(rates_before, float).tolist()
        w1 = np.asarray(rates_now, float).tolist()
        before, self._before = self._before, w0
        if before is None:  # no instrument yet
            return NO_FIT
        span = [0.0, 0.0, 0.0] if demand_span is None else np.asarray(demand_span, float).tolist()
        noise2, gain_min = self.settings.gyro_noise_rad_s ** 2, self.settings.gain_min
        terms = []  # per axis, the weighted sums' terms
        for a, d, w, w_next, b, sp in zip(alpha, d0, w0, w1, before, span):
            u, y, z = (d - w) * a, w_next - w, d - b
            one_minus, a_span = 1.0 - a, a * sp
            var = noise2 * (1.0 + one_minus * one_minus) + a_span * a_span  # numpy's ** 2 squares as x * x
            if abs(y) > (abs(d - w) + sp) * a / gain_min + JUMP_SIGMAS * math.sqrt(var):
                # a step no loop up to 1 / gain_min times the model's could make: the gyro jumped (a
                # bias's onset or end: the other checks' to see), and a fit across it would read a low gain
                self._count = self._next = 0
                return NO_FIT
            k = 1.0 / var
            kz = k * z
            terms.append((k, kz, k * u, k * y, kz * z, kz * u, kz * y))
        n, i = self._terms.shape[0] // 2, self._next
        self._terms[i] = list(zip(*terms))  # rows: term, columns: axis
        self._terms[i + n] = self._terms[i]
        self._next, self._count = (i + 1) % n, min(self._count + 1, n)
        if self._count < n:
            return NO_FIT
        gains, stats = [], []
        for sk, sz, su, sy, szz, szu, szy in zip(*self._terms[self._next:self._next + n].sum(axis=0).tolist()):
            szz, szu, szy = szz - sz * sz / sk, szu - sz * su / sk, szy - sz * sy / sk  # centred
            gains.append(_divide(szy, szu))
            stats.append((gain_min * szu - szy) * _sign(szu) / math.sqrt(szz) if szz > 0 else -math.inf)
        self.gain = np.array(gains)
        axis = first_argmax(stats)
        return GainFit(stats[axis], AXES[axis], self.detector.update(stats[axis]), gains[axis])


def _divide(num: float, den: float) -> float:
    """``num / den`` as numpy divides floats: a zero divisor gives a signed inf, or NaN for 0 / 0 and NaN / 0."""
    if den:
        return num / den
    if num != num or num == 0.0:
        return math.nan
    return math.copysign(math.inf, num) * math.copysign(1.0, den)


def _sign(x: float) -> float:
    """``np.sign``: -1, 0 (for either zero) or 1, NaN for NaN."""
    return 1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0 if x == 0.0 else math.nan
