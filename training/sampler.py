"""The one interface every sampler sits behind: which inputs to simulate next, and at what tolerance.

A sampler draws from the shared candidate pool (so every method sees the same candidates),
proposes a batch, sets each run's tolerance, and learns from what the runs returned:

    start(ctx)                     once, before the first run
    propose(n, ctx) -> x_unit      the next n inputs in [-1, 1]^dim (taken out of the pool)
    propose_batch(n, ctx, pending) the same, with the inputs of the runs still in flight
                                   ``pending (m, dim)`` taken into account; the loop calls this
    tolerance(x_unit, ctx) -> eps  the tolerance of each run (eps_ref unless adaptive)
    observe(x_unit, reward, eps, ctx)
    end_round(ctx)                 after the classifier is refit (Algorithm 1, lines 19-21)

A sampler that only defines ``propose`` gets a ``propose_batch`` that ignores what is pending
(pending inputs have left the pool, so none is proposed twice). With nothing pending,
``propose_batch(n, ctx, empty)`` must be ``propose(n, ctx)``: a fit with one run in flight is the
sequential one. `pending_radius` and `far_from` are the distance penalty the built-in samplers
apply to pending runs.

``round_size`` is how many runs make one inner loop (the classifier is refit after each).
``ctx`` is the loop's `training.algorithm1.Context`: the pool, the current classifier, the runs so
far. This module imports none of the samplers; they import it, and `training.samplers` names them.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


class Sampler:
    """Base: uniform proposals from the pool at the fixed tolerance ``eps_ref``."""

    name = "base"
    adaptive = False
    round_size = 10
    uses_classifier = False

    def start(self, ctx) -> None:
        self.ctx = ctx

    @property
    def converged(self) -> bool:
        """The sampler's own stopping rule (the trainer also stops on its budget); none here."""
        return False

    def propose(self, n: int, ctx) -> np.ndarray:
        ctx.pool.ensure(n)
        idx = ctx.rng.choice(ctx.pool.alive_indices(), size=n, replace=False)
        return ctx.pool.take(idx)

    def propose_batch(self, n: int, ctx, pending: np.ndarray) -> np.ndarray:
        """``n`` inputs while the runs at ``pending`` are in flight (default: `propose`)."""
        return self.propose(n, ctx)

    def tolerance(self, x_unit: np.ndarray, ctx) -> np.ndarray:
        return np.full(len(x_unit), ctx.eps_ref)

    def critic_estimate(self, x_unit: np.ndarray):
        """The critic's ``rbar`` before the run, or ``None`` for samplers without a critic."""
        return None

    def observe(self, x_unit, reward, eps, ctx) -> None:
        pass

    def end_round(self, ctx) -> None:
        pass


def pending_radius(n_points: int, dim: int, share: float = 0.5) -> float:
    """``share`` of the spacing of ``n_points`` spread evenly over ``[-1, 1]^dim``: how near a
    pending run a candidate may be before it counts as the same question asked twice."""
    return share * (2.0**dim / max(1, n_points)) ** (1.0 / dim)


def far_from(points: np.ndarray, blockers: np.ndarray, radius: float) -> np.ndarray:
    """Which ``points`` lie at least ``radius`` from every one of ``blockers`` (all, without any)."""
    blockers = np.asarray(blockers, float).reshape(-1, points.shape[1])
    if len(blockers) == 0 or radius <= 0:
        return np.ones(len(points), bool)
    return cKDTree(blockers).query(points)[0] >= radius
