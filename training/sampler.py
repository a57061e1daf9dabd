"""The one interface every sampler sits behind: which inputs to simulate next, and at what tolerance.

A sampler draws from the shared candidate pool (so every method sees the same candidates),
proposes a batch, sets each run's tolerance, and learns from what the runs returned:

    start(ctx)                     once, before the first run
    propose(n, ctx) -> x_unit      the next n inputs in [-1, 1]^dim (taken out of the pool)
    tolerance(x_unit, ctx) -> eps  the tolerance of each run (eps_ref unless adaptive)
    observe(x_unit, reward, eps, ctx)
    end_round(ctx)                 after the classifier is refit (Algorithm 1, lines 19-21)

``round_size`` is how many runs make one inner loop (the classifier is refit after each).
``ctx`` is the loop's `training.algorithm1.Context`: the pool, the current classifier, the runs so
far. This module imports none of the samplers; they import it, and `training.samplers` names them.
"""

from __future__ import annotations

import numpy as np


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

    def tolerance(self, x_unit: np.ndarray, ctx) -> np.ndarray:
        return np.full(len(x_unit), ctx.eps_ref)

    def critic_estimate(self, x_unit: np.ndarray):
        """The critic's ``rbar`` before the run, or ``None`` for samplers without a critic."""
        return None

    def observe(self, x_unit, reward, eps, ctx) -> None:
        pass

    def end_round(self, ctx) -> None:
        pass
