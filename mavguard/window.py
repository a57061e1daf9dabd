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
from .detector import FaultDetector
from .quantiles import chi2_quantile, log_chi2_sf
from .residual import QOI_NAMES


def difference_weights(n: int) -> np.ndarray:
    """Eigenvalues of the sum of ``n`` squared consecutive differences over sqrt 2 of white unit
    residuals: ``1 - cos(k pi / (n + 1))``, k = 1..n (the differences overlap, so the sum is not chi-square)."""
    return 1.0 - np.cos(np.arange(1, n + 1) * math.pi / (n + 1))


@functools.lru_cache(maxsize=64)
def _ruben_coefficients(weights: tuple, dof: float, tol: float, max_terms: int) -> tuple[float, ...]:
    """Ruben's mixing coefficients ``c_j`` (positive, summing to 1) with ``beta = min w``, until what
    is left of them is below ``tol``."""
    w = np.asarray(weights, float)
    beta = float(w.min())
    ratio = 1.0 - beta / w
    c = [float(np.prod((beta / w) ** (dof / 2)))]
    g: list[float] = []
    left, j = 1.0 - c[0], 0
    while left > tol and j < max_terms:
        j += 1
        g.append(float(np.sum(dof * ratio ** j) / 2))
        cj = float(np.dot(g[::-1], c)) / j
        c.append(cj)
        left -= cj
        q = cj / c[-2] if c[-2] > 0.0 else 1.0
        if q < 1.0:  # falling: each next ratio is below this one (c_j ~ j^a r^j), so what is left is below c_j q / (1 - q)
            left = min(left, cj * q / (1.0 - q))  # (1 - sum c itself rounds at ~1e-16)
    return tuple(c)


def weighted_chi2_sf(x: float, weights, dof: int, tol: float = 1e-15, max_terms: int = 50000) -> float:
    """``P(sum_k w_k X_k > x)``, ``X_k`` independent chi-square with ``dof`` each, ``w_k > 0``: Ruben's
    (1962) series in chi-square tails of ``x / beta``, ``beta = min w``, with ``3 W + 2 j`` dof; every
    term is positive, so a small tail is as exact as a large one (truncated where the coefficients
    left sum to less than ``tol``). The tails are in logs, stepped up two dof at a time:
    ``Q(x; d + 2) = Q(x; d) + e^-y y^(d/2) / Gamma(d/2 + 1)``, ``y = x / 2`` (no scipy: the daemon has none)."""
    w = tuple(float(v) for v in weights)
    c = _ruben_coefficients(w, float(dof), float(tol), int(max_terms))
    beta, n = min(w), int(dof) * len(w)
    xb = x / beta
    if xb <= 0.0:
        return 1.0
    y, log_y = 0.5 * xb, math.log(0.5 * xb)
    log_q, total = log_chi2_sf(xb, n), 0.0
    for j, cj in enumerate(c):
        if j:
            d = n + 2 * (j - 1)
            step = -y + 0.5 * d * log_y - math.lgamma(0.5 * d + 1.0)
            log_q = max(log_q, step) + math.log1p(math.exp(-abs(log_q - step)))
        total += cj * math.exp(log_q)
    return float(total)


@functools.lru_cache(maxsize=64)
def window_threshold(n: int, alpha: float, differences: bool) -> float:
    """The statistic's ``1 - alpha`` quantile with nothing wrong (white unit residuals, three QoIs)."""
    if not differences or n == 1:
        return chi2_quantile(1.0 - alpha, 3 * n)
    w = difference_weights(n)
    log_alpha, tol = math.log(alpha), alpha * 1e-4
    lo, hi = chi2_quantile(1.0 - alpha, 3 * n), 2.0 * chi2_quantile(1.0 - alpha, 3 * n)  # w < 2, mean w = 1
    for _ in range(100):  # bisection on the log tail (decreasing in x)
        mid = 0.5 * (lo + hi)
        if math.log(weighted_chi2_sf(mid, w, 3, tol=tol)) > log_alpha:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-9 * hi:
            break
    return 0.5 * (lo + hi)


def standardized_residuals(qois, q_a, dq, demand_span_rad_s, pitch_rad: float, tracking_uncertainty: float) -> list[float]:
    """``e = (q - q(a)) / dq``, with ``dq`` widened by the span of the commands that may have been
    flown (a sender faster than ATTITUDE, a late link, a late replacement), as the rate loop still
    remembers it (`mavguard.health.Health._remember`: body rates, per axis; in QoI units bounded
    through the kinematics), times ``tracking_uncertainty``."""
    sp = [0.0, 0.0, 0.0] if demand_span_rad_s is None else [abs(float(v)) for v in demand_span_rad_s]
    tan = abs(math.tan(pitch_rad))
    q_span = (sp[0], sp[0] + (sp[1] + sp[2]) * tan, sp[1] + sp[2])
    e = []
    for j in range(3):
        d = math.sqrt(dq[j] * dq[j] + (tracking_uncertainty * q_span[j]) ** 2)
        e.append((float(qois[j]) - q_a[j]) / d if d else math.nan)
    return e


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
        self._e2: deque[list[float]] = deque(maxlen=n)
        self._previous: list[float] | None = None

    def reset(self) -> None:
        self._e2.clear()
        self._previous = None

    def update(self, e) -> tuple[float, str | None, str | None]:
        # on floats: numpy's operations on the 3-vectors and its sum down the window's rows (row by
        # row, in order), at a fraction of the cost of small arrays once a judged input
        e = np.asarray(e, float).reshape(3).tolist()
        if not all(map(math.isfinite, e)):
            self.reset()
            return math.nan, None, None
        if self.differences:
            previous, self._previous = self._previous, e
            if previous is None:
                return math.nan, None, None
            root2 = math.sqrt(2.0)
            e = [(v - p) / root2 for v, p in zip(e, previous)]  # white residuals: the same spread; a slow model error: cancels
        self._e2.append([v * v for v in e])
        if len(self._e2) < self._e2.maxlen:
            return math.nan, None, None
        rows = iter(self._e2)
        per_qoi = list(next(rows))
        for row in rows:
            per_qoi = [a + b for a, b in zip(per_qoi, row)]
        stat = per_qoi[0] + per_qoi[1] + per_qoi[2]  # chi-square, 3 W dof with nothing wrong
        best = 0 if per_qoi[0] >= per_qoi[1] and per_qoi[0] >= per_qoi[2] else (1 if per_qoi[1] >= per_qoi[2] else 2)
        return stat, QOI_NAMES[best], self.detector.update(stat)
