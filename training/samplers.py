"""Samplers behind one interface: which inputs to simulate next, and at what tolerance.

A sampler draws from the shared candidate pool (so every method sees the same candidates),
proposes a batch, sets each run's tolerance, and learns from what the runs returned:

    start(ctx)                     once, before the first run
    propose(n, ctx) -> x_unit      the next n inputs in [-1, 1]^dim (taken out of the pool)
    tolerance(x_unit, ctx) -> eps  the tolerance of each run (eps_ref unless adaptive)
    observe(x_unit, reward, eps, ctx)
    end_round(ctx)                 after the classifier is refit (Algorithm 1, lines 19-21)

``round_size`` is how many runs make one inner loop (the classifier is refit after each).
The fixed-tolerance samplers (``random``, ``greedy``, the baselines) run at ``eps_ref``;
``greedy_ac`` and ``sac`` adapt it (eq. 12 / 18) between ``eps_min`` and ``eps_max``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .sac import SACConfig, StatelessSAC


@dataclass(frozen=True)
class AdaptiveTolerance:
    """eq. 12: ``eps(a) = bound(|d_t * rbar(a)|, eps_min, eps_max)``."""

    d_t: float = 1.0 / 3.0
    """Tolerance per unit of estimated distance to the boundary. The paper leaves it to the user;
    ours: a QoI noise ``eps * |y|`` puts a noise of about ``eps`` on a margin near its limit, so
    ``eps = d_t |rbar|`` flips a label with probability ``Phi(-1 / d_t)`` where the critic is right:
    1/3 keeps that at Phi(-3) = 0.13 % (0.5 allowed 2.3 %, and cost the quadrotor a point of
    misclassification at 300 runs)."""
    eps_min_factor: float = 0.2
    """eps_min = factor * eps_ref (paper Section VII.A: 0.2)."""
    eps_max_factor: float = 5.0
    """eps_max = factor * eps_ref (paper Section VII.A: 5)."""

    def __call__(self, rbar: np.ndarray, eps_ref: float) -> np.ndarray:
        return np.clip(np.abs(self.d_t * np.asarray(rbar, float)), self.eps_min_factor * eps_ref, self.eps_max_factor * eps_ref)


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


class RandomSampler(Sampler):
    """Uniform random: the floor every method must beat."""

    name = "random"


def _greedy_pick(ctx, n: int) -> np.ndarray:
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
        return _greedy_pick(ctx, n)


class _CriticMixin:
    """A stateless SAC whose critic estimates the reward of a candidate before it is run."""

    sac_config = SACConfig()
    tol = AdaptiveTolerance()

    def _make_sac(self, ctx):
        self.sac = StatelessSAC(ctx.dim, self.sac_config, seed=int(ctx.rng.integers(2**31)))

    def critic_estimate(self, x_unit):
        if self.sac.n_samples_ == 0:
            return None
        return self.sac.predict_reward(x_unit)

    def tolerance(self, x_unit, ctx):
        rbar = self.critic_estimate(x_unit)
        if rbar is None:  # nothing learned yet: no reason to trust a tight tolerance
            return np.full(len(x_unit), self.tol.eps_max_factor * ctx.eps_ref)
        return self.tol(rbar, ctx.eps_ref)  # eq. 12 / 18

    def observe(self, x_unit, reward, eps, ctx):
        self.sac.observe(x_unit, reward)  # eq. 9, 10: gradient steps over all samples seen


class GreedyACSampler(_CriticMixin, GreedySampler):
    """Greedy selection with the critic-adaptive tolerance (eq. 18): the paper's best performer."""

    name = "greedy_ac"
    adaptive = True

    def start(self, ctx):
        super().start(ctx)
        self._make_sac(ctx)


@dataclass(frozen=True)
class Algorithm1Config:
    """Algorithm 1's own knobs (the SAC's are in ``SACConfig``)."""

    inner_runs: int = 10
    """Runs per inner loop (lines 5-18) before the SVM is refit."""
    r_c: float = -0.05
    """Boundary cut-off: runs with reward >= r_c join the boundary set A^b (line 12)."""
    d_b: float = 0.05
    """Boundary-neighbourhood radius in the normalized space (eq. 14)."""
    proposals: int = 16
    """Actor proposals per run. 1 is Algorithm 1 as printed (line 6-7: one proposal, snapped;
    the ``sac_paper`` sampler). With K > 1 the K proposals are snapped to the pool and the one of
    best ``closeness + novelty * d_min`` is run (``d_min``: distance to the nearest input run so
    far; ``closeness`` by ``score``)."""
    novelty: float = 0.3
    """Weight of the distance to the nearest run in that choice (reward units per unit distance;
    1.0 spread the quadrotor's runs so far that they no longer concentrated on the boundary)."""
    two_sided: bool = True
    """With K > 1, alternate the choice between candidates the current SVM calls valid and invalid
    (paper [5]'s two-sided rule): the reward ``-|f_hat|`` is often much steeper on one side, and
    an actor left alone settles on the flat side, starving the SVM of the other class."""
    pool_candidates: int = 16
    """Not in the paper (0 = off). With K > 1, also score this many uniformly drawn remaining pool
    points beside the actor's K: a single Gaussian actor covers one stretch of the boundary at a
    time, and the ranking (``score``) plus the novelty term can then pick boundary points the actor
    has not reached yet."""
    score: str = "svm"
    """How the K candidates are ranked: ``critic`` (``rbar`` from the critic, Algorithm 1's own
    estimate) or ``svm`` (``-|s(x)|``, the current SVM's distance to its boundary, paper [5]'s
    rule applied to the actor's proposals), each plus the novelty bonus."""


class SACSampler(_CriticMixin, Sampler):
    """Algorithm 1: the actor proposes, the proposal snaps to the pool, the critic sets the tolerance."""

    name = "sac"
    adaptive = True

    def __init__(self, config: Algorithm1Config = Algorithm1Config(), sac_config: SACConfig | None = None,
                 tol: AdaptiveTolerance | None = None):
        self.config = config
        self.round_size = config.inner_runs
        if sac_config is not None:
            self.sac_config = sac_config
        if tol is not None:
            self.tol = tol

    def start(self, ctx):
        super().start(ctx)
        self._make_sac(ctx)
        self.boundary = []  # A^b

    def propose(self, n, ctx):
        k = self.config.proposals
        if k <= 1 or self.sac.n_samples_ == 0:
            a_new = self.sac.sample(n)  # line 6
            return ctx.pool.snap(a_new)  # line 7, eq. 13
        # The paper's boundary-neighbourhood removal (eq. 14) pushes the snap away from explored
        # points, but the actor never learns of it and keeps proposing there. Ours: the actor
        # proposes K points per run, each snapped to the pool (eq. 13), joined by a few uniform
        # pool points; the one ranked nearest the boundary (by the SVM, or the critic: `score`)
        # on the side whose turn it is wins, plus a bonus for being far from every run so far.
        idx = ctx.pool.nearest(self.sac.sample(k * n))
        if self.config.pool_candidates > 0:
            alive = ctx.pool.alive_indices()
            m = min(self.config.pool_candidates * n, len(alive))
            idx = np.concatenate([idx, ctx.rng.choice(alive, size=m, replace=False)])
        idx = np.unique(idx)
        pts = ctx.pool.points[idx]
        d_min = cKDTree(self.sac.x_unit_).query(pts)[0]
        s = ctx.classifier.decision_function(pts) if ctx.classifier is not None and ctx.n_classes_seen == 2 else None
        closeness = -np.abs(s) if self.config.score == "svm" and s is not None else self.sac.predict_reward(pts)
        score = closeness + self.config.novelty * d_min
        if self.config.two_sided and s is not None:
            side = s >= 0
            chosen = []
            for j in range(n):
                want = (ctx.runs + j) % 2 == 0  # valid side on even runs, invalid on odd
                ok = (side == want) & ~np.isin(idx, chosen)
                if not ok.any():
                    ok = ~np.isin(idx, chosen)
                if not ok.any():
                    break
                chosen.append(idx[ok][np.argmax(score[ok])])
            best = np.asarray(chosen, int)
        else:
            best = idx[np.argsort(-score, kind="stable")[:n]]
        return ctx.pool.take(best)

    def observe(self, x_unit, reward, eps, ctx):
        for x, r in zip(x_unit, reward):
            if r >= self.config.r_c:  # lines 12-14
                self.boundary.append(np.array(x))
        super().observe(x_unit, reward, eps, ctx)  # lines 15-17

    def end_round(self, ctx):
        if self.boundary:  # lines 20-21, eq. 14
            ctx.pool.remove_near(np.stack(self.boundary), self.config.d_b)


#: Algorithm 1 exactly as printed: one actor proposal per run, snapped to the pool (eq. 13), the
#: critic only setting the tolerance (eq. 12); boundary neighbourhoods removed (eq. 14).
PAPER_ALGORITHM1 = Algorithm1Config(proposals=1, pool_candidates=0, score="critic", two_sided=False, novelty=0.0)


class PaperSACSampler(SACSampler):
    """Algorithm 1 literally (`PAPER_ALGORITHM1`), kept to measure what our changes buy."""

    name = "sac_paper"

    def __init__(self, config: Algorithm1Config = PAPER_ALGORITHM1, sac_config: SACConfig | None = None,
                 tol: AdaptiveTolerance | None = None):
        super().__init__(config, sac_config, tol)


SAMPLERS = {
    "random": RandomSampler,
    "greedy": GreedySampler,
    "greedy_ac": GreedyACSampler,
    "sac": SACSampler,
    "sac_paper": PaperSACSampler,
}
DEFAULT_SAMPLER = "sac"


def make_sampler(name: str) -> Sampler:
    from mavguard.errors import ConfigError

    _register_anchors()
    try:
        return SAMPLERS[name]()
    except KeyError:
        raise ConfigError("sampler", f"{name!r} is not a sampler", ", ".join(SAMPLERS)) from None


def _register_anchors() -> None:
    """The baselines of anchors.md live in their own module; register them when present."""
    try:
        from . import anchors
    except ImportError:
        return
    SAMPLERS.update(anchors.SAMPLERS)
