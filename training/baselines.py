"""The paper's own comparison samplers: uniform random and greedy margin sampling (paper [5]).

    random     uniform draws from the pool: the floor every method must beat
    greedy     paper [5]: the believed-valid and the believed-invalid pool points of least
               ``|s(x)|``, at the fixed tolerance ``eps_ref``; a batch, or runs in flight, spread
               by a distance penalty (`greedy_pick`)

Both run at ``eps_ref``. ``greedy_ac`` (greedy selection with Algorithm 1's critic setting the
tolerance) lives beside Algorithm 1, in `training.algorithm1`.
"""

from __future__ import annotations

import numpy as np

from .sampler import Sampler, far_from, pending_radius


class RandomSampler(Sampler):
    """Uniform random: the floor every method must beat."""

    name = "random"


def greedy_pick(ctx, n: int, pending: np.ndarray | None = None) -> np.ndarray:
    """Paper [5]: the believed-valid and the believed-invalid pool points of least |s(x)|,
    alternating sides (x+ first; the other side when one is empty).

    Given ``pending`` (the inputs of runs in flight, possibly none), a pick must also lie at least
    `pending_radius` from every pending input and every earlier pick of the batch: the least
    |s(x)| on its side that does, the least |s(x)| outright when none does. Without it, the picks
    are paper [5]'s as they stand (a batch of them may bunch up).
    """
    idx_alive = ctx.pool.alive_indices()
    s = ctx.classifier.decision_function(ctx.pool.points[idx_alive])
    pos, neg = idx_alive[s >= 0], idx_alive[s < 0]
    sides = [pos[np.argsort(np.abs(s[s >= 0]), kind="stable")], neg[np.argsort(np.abs(s[s < 0]), kind="stable")]]
    free = [np.ones(len(sides[0]), bool), np.ones(len(sides[1]), bool)]
    blockers = [] if pending is None else list(np.asarray(pending, float).reshape(-1, ctx.dim))
    spread = pending is not None
    radius = pending_radius(ctx.runs + len(blockers) + n, ctx.dim) if spread else 0.0
    chosen = []
    while len(chosen) < n:
        left = [int(f.sum()) for f in free]
        side = 0 if (len(chosen) % 2 == 0 and left[0]) or not left[1] else 1
        if not left[side]:
            break
        slots = np.flatnonzero(free[side])
        ok = far_from(ctx.pool.points[sides[side][slots]], np.asarray(blockers), radius) if spread else None
        slot = slots[np.argmax(ok)] if ok is not None and ok.any() else slots[0]  # argmax: the first far one
        free[side][slot] = False
        chosen.append(sides[side][slot])
        blockers.append(ctx.pool.points[sides[side][slot]])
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
        return self._propose(n, ctx, None)

    def propose_batch(self, n: int, ctx, pending: np.ndarray) -> np.ndarray:
        return self._propose(n, ctx, pending)

    def _propose(self, n: int, ctx, pending) -> np.ndarray:
        ctx.pool.ensure(n)
        if ctx.classifier is None or ctx.runs < self.initial_design or ctx.n_classes_seen < 2:
            return super().propose(n, ctx)
        return greedy_pick(ctx, n, pending)
