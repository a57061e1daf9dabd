"""The paper's own comparison samplers: uniform random and greedy margin sampling (paper [5]).

    random     uniform draws from the pool: the floor every method must beat
    greedy     paper [5]: the believed-valid and the believed-invalid pool points of least
               ``|s(x)|``, at the fixed tolerance ``eps_ref``

Both run at ``eps_ref``. ``greedy_ac`` (greedy selection with Algorithm 1's critic setting the
tolerance) lives beside Algorithm 1, in `training.algorithm1`.
"""

from __future__ import annotations

import numpy as np

from .sampler import Sampler


class RandomSampler(Sampler):
    """Uniform random: the floor every method must beat."""

    name = "random"


def greedy_pick(ctx, n: int) -> np.ndarray:
    """Paper [5]: the believed-valid and the believed-invalid pool points of least |s(x)|."""
    idx_alive = ctx.pool.alive_indices()
    s = ctx.classifier.decision_function(ctx.pool.points[idx_alive])
    chosen = []
    pos, neg = idx_alive[s >= 0], idx_alive[s < 0]
    sp, sn = np.abs(s[s >= 0]), np.abs(s[s < 0])
    op, on = pos[np.argsort(sp, kind="stable")], neg[np.argsort(sn, kind="stable")]
    ip = in_ = 0
    while len(chosen) < n:
        # alternate sides, x+ first; fall back to the other side when one is empty
        take_pos = (len(chosen) % 2 == 0 and ip < len(op)) or in_ >= len(on)
        if take_pos and ip < len(op):
            chosen.append(op[ip]); ip += 1
        elif in_ < len(on):
            chosen.append(on[in_]); in_ += 1
        else:
            break
    return ctx.pool.take(np.asarray(chosen, int))


class GreedySampler(Sampler):
    """Paper [5]: two-sided SVM margin sampling at the fixed tolerance ``eps_ref``.

    Needs both classes to start: a small random design whose runs count in its budget.
    """

    name = "greedy"
    round_size = 2
    uses_classifier = True
    initial_design = 10

    def propose(self, n: int, ctx) -> np.ndarray:
        ctx.pool.ensure(n)
        if ctx.classifier is None or ctx.runs < self.initial_design or ctx.n_classes_seen < 2:
            return super().propose(n, ctx)
        return greedy_pick(ctx, n)
