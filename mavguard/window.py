"""A windowed test beside eq. 16's per-input one: does the measured QoIs' spread grow? (Fig. 15)

Eq. 16-17 judge one input at a time, and ``standardized`` does the same (``|r - rbar(a)|`` over its
expected size, against ``z_limit``). That catches jumps. A rise of the sensors' noise (Fig. 15:
the QoI noise to 3 sigma0) it does not: eq. 16's residual is the critic's own error at ``a`` plus
the QoIs' error pushed through the reward, and the critic's error (about 0.035 in reward over the
box for the test fixture) is larger than 3 sigma0 of noise pushed through the reward (about 0.02
per sigma0), so single inputs stay below any cutoff that is silent in legitimate flying.

This check (our addition, not in the paper; eq. 16-17 are per input) looks at the part of eq. 16's
residual that the critic's error does not blur: the measured QoIs ``q`` against the QoIs ``q(a)`` of
the input (`mavguard.residual.qois_of_inputs`), each standardized by its expected deviation ``dq``
at that input and manoeuvre (the same ``dq`` the standardized statistic pushes through the reward:
sensor noise, the Kalman filter's spread and lag, the rate loop's tracking uncertainty), ``e = (q -
q(a)) / dq``. With ``window_of: differences`` (the default) it takes consecutive differences ``(e_i
- e_(i-1)) / sqrt 2``: white sensor noise keeps its spread, while the slowly varying errors of the
``dq`` model in hard flying (at 100 Hz the tracking and filter-lag errors hardly change from one
sample to the next) cancel; a sum of their levels (``levels``) would alarm there (a 90 s hard
flight: levels over 4 inputs up to 114 against their chi-square cutoff 67 at 1e-9; the default
differences over 6 up to 27 against 78). Their
squares over the last ``window_inputs`` judged inputs and the three QoIs are the statistic. The
differences overlap, so it is not chi-square: with white unit residuals it is ``sum_k w_k X_k``,
``X_k`` chi-square with 3 dof, ``w_k = 1 - cos(k pi / (W + 1))``; the cutoff is its exact ``1 -
window_alpha`` quantile (Ruben's series), floor of a `mavguard.detector.FaultDetector` (whose
calibration can only raise it: ``mean + sensor_k_sigma sd`` of the calibration's sums) with the
daemon's debounce and clearing. The axis named is the QoI with the largest share of the sum. An
input that is not judged empties the window (as `mavguard.tracking` does); `mavguard.health` judges
only flown offboard commands and uncommanded flight (not the sticks, not a fallback). Pure:
standardized residuals in, events out.
"""

from __future__ import annotations

import functools
import math
from collections import deque

import numpy as np

from .config import DetectorConfig
from .consistency import chi2_quantile
from .detector import FaultDetector

QOI_NAMES = ("p", "phi_dot", "theta_dot")


def difference_weights(n: int) -> np.ndarray:
    """Eigenvalues of the sum of ``n`` squared consecutive differences over sqrt 2 of white unit
    residuals: ``1 - cos(k pi / (n + 1))``, k = 1..n (the differences overlap, so the sum is not chi-square)."""
    return 1.0 - np.cos(np.arange(1, n + 1) * math.pi / (n + 1))


def weighted_chi2_sf(x: float, weights, dof: float, tol: float = 1e-15, max_terms: int = 20000) -> float:
    """``P(sum_k w_k X_k > x)``, ``X_k`` independent chi-square with ``dof`` each, ``w_k > 0``: Ruben's
    (1962) series in chi-square tails with ``beta = min w``; every term is positive, so a small tail is
    as exact as a large one (truncated where the coefficients left sum to less than ``tol``)."""
    from scipy.stats import chi2

    w = np.asarray(weights, float)
    beta, n = float(w.min()), dof * len(w)
    ratio = 1.0 - beta / w
    c = [float(np.prod((beta / w) ** (dof / 2)))]
    g: list[float] = []
    total, left, j = c[0] * chi2.sf(x / beta, n), 1.0 - c[0], 0
    while left > tol and j < max_terms:
        j += 1
        g.append(float(np.sum(dof * ratio ** j) / 2))
        cj = float(np.dot(g[::-1], c)) / j
        c.append(cj)
        left -= cj
        total += cj * chi2.sf(x / beta, n + 2 * j)
    return float(total)


@functools.lru_cache(maxsize=64)
def window_threshold(n: int, alpha: float, differences: bool) -> float:
    """The statistic's ``1 - alpha`` quantile with nothing wrong (white unit residuals, three QoIs)."""
    if not differences or n == 1:
        return chi2_quantile(1.0 - alpha, 3 * n)
    from scipy.optimize import brentq

    w = difference_weights(n)
    lo, hi = chi2_quantile(1.0 - alpha, 3 * n), 2.0 * chi2_quantile(1.0 - alpha, 3 * n)  # w < 2, mean w = 1
    return float(brentq(lambda x: math.log(weighted_chi2_sf(x, w, 3.0, tol=alpha * 1e-4)) - math.log(alpha), lo, hi, xtol=1e-6))


class WindowCheck:
    """``update(e)`` with ``e = (q - q(a)) / dq`` (three QoIs) → (statistic, axis, event); ``reset()``
    when an input is not judged."""

    def __init__(self, settings: DetectorConfig):
        self.settings = settings
        self.differences = settings.window_of == "differences"
        n = settings.window_inputs
        self.dof = 3 * n
        self.threshold = window_threshold(n, settings.window_alpha, self.differences)
        self.detector = FaultDetector(self.threshold, settings, floor=self.threshold, k_sigma=settings.sensor_k_sigma,
                                      alarm_while_calibrating=False)
        self._e2: deque[np.ndarray] = deque(maxlen=n)
        self._previous: np.ndarray | None = None

    def reset(self) -> None:
        self._e2.clear()
        self._previous = None

    def update(self, e) -> tuple[float, str | None, str | None]:
        e = np.asarray(e, float).reshape(3)
        if not np.all(np.isfinite(e)):
            self.reset()
            return math.nan, None, None
        if self.differences:
            previous, self._previous = self._previous, e
            if previous is None:
                return math.nan, None, None
            e = (e - previous) / math.sqrt(2.0)  # white residuals: the same spread; a slow model error: cancels
        self._e2.append(e * e)
        if len(self._e2) < self._e2.maxlen:
            return math.nan, None, None
        per_qoi = np.sum(self._e2, axis=0)
        stat = float(per_qoi.sum())  # chi-square, 3 W dof with nothing wrong
        return stat, QOI_NAMES[int(np.argmax(per_qoi))], self.detector.update(stat)
