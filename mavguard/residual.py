"""How large eq. 16's residual should be at an input and a manoeuvre, so that it can be standardized.

The residual ``r_observed - rbar(a)`` has two parts when nothing is wrong:

- the critic's own error at ``a``, ``r(q(a)) - rbar(a)``. `CriticErrorModel` measures it at load
  on held-out inputs drawn over the trained box (seeded; the QoIs of an input are the
  quadrotor's kinematics, ``p = phi_dot - psi_dot sin(theta)``, so the true reward of every
  held-out input is exact) and keeps, per bin of the critic's own ``rbar``, the error's
  ``quantile`` as a scale (a conformal bound, divided by the normal quantile of the same level so
  that it reads as one standard deviation);
- the measured QoIs' distance from the QoIs of ``a``: sensor noise, the Kalman filter's spread,
  and the rate loop's lag in a transient (the vehicle is between the demand it was given and the
  lag model of it; ``tracking_uncertainty`` times that distance is its expected error). Each
  QoI's expected deviation ``dq_j`` is pushed through the reward: the larger of
  ``|r(q(a) ± dq_j e_j) - r(q(a))|`` (the reward is piecewise linear with kinks, so one-sided
  differences, not a derivative).

``expected = sqrt(s_c(rbar)^2 + sum_j dr_j^2)``; the standardized statistic is
``|r_observed - rbar(a)| / expected``, compared with ``detector.z_limit``.
"""

from __future__ import annotations

import math
from bisect import bisect_right

import numpy as np

from .quantiles import normal_quantile

HELD_OUT_SEED = 20261216
"""Seed of the held-out inputs: the same error model for the same model file."""


def reward_of_qois(envelope, qois: np.ndarray) -> np.ndarray:
    """``-|f_hat(q)|`` of QoI rows ``[p, phi_dot, theta_dot]``."""
    return -np.abs(envelope.f_hat(qois))


QOI_NAMES = ("p", "phi_dot", "theta_dot")
"""The daemon's QoIs, in the order `qois_of_inputs` gives them (and the checks name their axes)."""


def qois_of_inputs(a: np.ndarray) -> np.ndarray:
    """``[p, phi_dot, theta_dot]`` of inputs ``[phi, theta, psi, phi_dot, theta_dot, psi_dot]`` (rows)."""
    a = np.atleast_2d(np.asarray(a, float))
    out = np.empty((len(a), 3))
    # p of `euler_rates_to_body` (phi_dot - psi_dot sin theta), the same numpy operations, without
    # the q and r it also computes (the daemon calls this twice a sample)
    out[:, 0] = a[:, 3] - a[:, 5] * np.sin(a[:, 1])
    out[:, 1] = a[:, 3]
    out[:, 2] = a[:, 4]
    return out


class CriticErrorModel:
    """Per-bin scale of the critic's error against ``rbar`` (module docstring)."""

    def __init__(self, edges: np.ndarray, scales: np.ndarray, n: int, quantile: float):
        self.edges = np.asarray(edges, float)
        self.scales = np.asarray(scales, float)
        self.n = int(n)
        self.quantile = float(quantile)
        self._edges = tuple(float(e) for e in self.edges)  # for `scale`, once a sample
        self._scales = tuple(float(s) for s in self.scales)

    @classmethod
    def fit(cls, model, n: int = 20000, bins: int = 12, quantile: float = 0.995) -> CriticErrorModel:
        rng = np.random.default_rng(HELD_OUT_SEED)
        a = rng.uniform(model.box.lo, model.box.hi, size=(n, len(model.box.lo)))
        rbar = model.critic_reward(a)
        err = np.abs(reward_of_qois(model.envelope, qois_of_inputs(a)) - rbar)
        edges = np.quantile(rbar, np.linspace(0.0, 1.0, bins + 1))
        which = np.clip(np.searchsorted(edges, rbar, side="right") - 1, 0, bins - 1)
        z = normal_quantile(0.5 + 0.5 * quantile)
        scales = np.array([np.quantile(err[which == b], quantile) / z if np.any(which == b) else np.quantile(err, quantile) / z
                           for b in range(bins)])
        return cls(edges, scales, n, quantile)

    def scale(self, rbar: float) -> float:
        # np.searchsorted(edges, rbar, side="right") - 1, clipped to the bins; bisect_right puts a
        # NaN after every edge, as searchsorted does
        b = min(max(bisect_right(self._edges, float(rbar)) - 1, 0), len(self._scales) - 1)
        return self._scales[b]


def expected_size(envelope, critic_scale: float, q_expected: np.ndarray, dq: np.ndarray) -> tuple[float, np.ndarray]:
    """``(expected, dr)``: the residual's expected size and each QoI's share ``dr_j`` of it."""
    expected, dr = expected_sizes(envelope, [critic_scale], np.asarray(q_expected, float).reshape(1, 3),
                                  np.asarray(dq, float).reshape(1, 3))
    return float(expected[0]), dr[0]


def expected_sizes(envelope, critic_scales, q_expected: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`expected_size` of ``n`` rows at once (``n`` scales as floats, ``(n, 3)`` QoIs and deviations):
    elementwise and within-row operations only, so each row's result is the one it gets alone.
    A live sample's one row on Python floats (numpy's operations in its order: a third of the cost
    of the arrays'), a replay's batch on arrays (`_expected_sizes_of_arrays`, the same bits)."""
    if len(critic_scales) > FLOAT_ROWS:
        return _expected_sizes_of_arrays(envelope, critic_scales, q_expected, dq)
    q = np.asarray(q_expected, float).reshape(-1, 3).tolist()
    dq = np.asarray(dq, float).reshape(-1, 3).tolist()
    rows = []
    for qq, dd in zip(q, dq):
        rows.append(qq)
        for j in range(3):  # row 1 + 2 j: QoI j plus its deviation; row 2 + 2 j: minus
            up, down = list(qq), list(qq)
            up[j] += dd[j]
            down[j] -= dd[j]
            rows += (up, down)
    r = reward_of_qois(envelope, np.array(rows, float).reshape(-1, 3)).tolist()
    expected, drs = [], []
    for i, s in enumerate(critic_scales):
        r0, dr = r[7 * i], []
        for j in range(3):
            up, down = abs(r[7 * i + 1 + 2 * j] - r0), abs(r[7 * i + 2 + 2 * j] - r0)
            dr.append(down if down > up else up)  # max(up, down) as Python's max takes it (the first unless the second is larger)
        # the scales squared by libm's pow as before (numpy squares by x * x: at times a bit apart); the
        # squares of dr as numpy's (x * x), summed left to right as numpy sums three
        expected.append(math.sqrt(float(s) ** 2 + (dr[0] * dr[0] + dr[1] * dr[1] + dr[2] * dr[2])))
        drs.append(dr)
    return np.array(expected, float), np.array(drs, float).reshape(-1, 3)


FLOAT_ROWS = 2
"""`expected_sizes` takes up to this many rows on floats (a live sample has one), more on arrays."""
_UP, _DOWN, _QOI = np.array([1, 3, 5]), np.array([2, 4, 6]), np.array([0, 1, 2])


def _expected_sizes_of_arrays(envelope, critic_scales, q_expected: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`expected_sizes` on arrays: the many rows of a replay's batch."""
    q = np.asarray(q_expected, float).reshape(-1, 3)
    n = len(q)
    rows = np.empty((n, 7, 3))
    rows[:] = q[:, None, :]
    rows[:, _UP, _QOI] += dq  # row 1 + 2 j: QoI j plus its deviation; row 2 + 2 j: minus
    rows[:, _DOWN, _QOI] -= dq
    r = reward_of_qois(envelope, rows.reshape(7 * n, 3)).reshape(n, 7)
    up, down = np.abs(r[:, 1::2] - r[:, :1]), np.abs(r[:, 2::2] - r[:, :1])
    dr = np.where(down > up, down, up)  # max(up, down) as Python's max takes it (the first unless the second is larger)
    # the scales squared as floats, by libm's pow as before (numpy squares by x * x: at times a bit apart)
    return np.sqrt(np.array([float(s) ** 2 for s in critic_scales]) + np.sum(dr ** 2, axis=1)), dr
