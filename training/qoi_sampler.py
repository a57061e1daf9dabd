"""``qoi_akmcs``: inputs where a regression of every QoI is least sure of the sign of ``f_hat``.

AK-MCS (Echard et al. 2011) asks a Kriging model of the limit-state function where
``U = |mu| / sigma`` is least. Ours regresses each QoI, not the margin: a Gaussian process per QoI
(constant * ARD RBF on the unit box, QoIs standardized), each run's noise given to it as the known
variance of a run at its tolerance, ``(eps * |y|)^2`` (the simulator's noise model, Section VII.A).
The binding limit's margin is affine in its QoI, so its mean and spread follow from that QoI's
posterior: ``mu_m = sign (mu_q - value) / s``, ``sigma_m = sigma_q / s``; the proposal is the alive
pool point (of a random subset) of least ``U = |mu_m| / sigma_m`` among the limits' least margins,
a batch the ``n`` least.

A QoI whose runs are all positive is regressed as ``log q`` (``log_positive``; there the relative
noise is the same ``eps`` at every input), and mapped back.

The tolerance is eq. 12's ``d_t |rbar|`` with ``rbar = -|mu_m|`` (far from the boundary a loose run
cannot flip a label), never tighter than ``sigma_factor * sigma_m``, the regression's own
uncertainty there (a run much more precise than what is known at its input costs
``(eps_ref / eps)^2``; ``qoi_akmcs``'s, not ``akmcs_cover``'s), bounded to ``[eps_min, eps_max]``.

The hyper-parameters are refit by maximum likelihood every ``refit_every`` runs (warm-started);
between, only the Cholesky factor is updated. ``regression(x_unit)`` is the posterior mean of
``f_hat``; the bench draws its sign's misclassification against the runs. The shipped SVM is not
fitted to it: the trainer ranks its own regressions of these runs, held out, as for every sampler
(`training.trainer`; its ``gp_log`` source is this model, refitted). Shipped directly, it cost the
quadrotor the per-QoI intersection (akmcs_cover@300 seeds 0-2: 1.57 / 1.20 / 1.29 % against
0.63 / 0.40 / 0.88 % ranked), and bar10 the additive GP.

``akmcs_cover`` (`COVER_CONFIG`, ours) also covers the box: a scrambled Sobol design of a fifth of
the run budget first, then every fifth run from the same sequence, the processes conditioned on
every run, the tolerance eq. 12's own (no sigma floor), and no run looser than ``2 eps_ref``.
AK-MCS has none of these: it scores a fixed Monte Carlo population with one Kriging model refitted
after each point.

``akmcs_fixed`` (`FIXED_CONFIG`) is ``akmcs_cover`` with every run at ``eps_ref``: for a simulator
whose looser runs cost no less (the ``iterative`` cost model), where the adaptive tolerance only
loses accuracy.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from scipy.stats import qmc
from sklearn.gaussian_process import GaussianProcessRegressor

from .classifier import positive_qois
from .gp_kernels import qoi_kernel
from .sampler import Sampler, far_from, pending_radius


@dataclass(frozen=True)
class QoIAKMCSConfig:
    initial_design: int = 10
    """Uniform runs at ``eps_max`` before the first regression."""
    n_candidates: int = 4000
    """Alive pool points scored per proposal (a random subset)."""
    refit_every: int = 30
    """Runs between maximum-likelihood refits of the kernel hyper-parameters."""
    d_t: float = 1.0 / 3.0
    """eq. 12's tolerance per unit of estimated distance to the boundary (as Algorithm 1's)."""
    sigma_factor: float = 1.0
    """The tolerance is at least this times the regression's ``sigma_m`` at the input (0: eq. 12
    alone, as ``akmcs_cover``). With a floor, a regression that knows little everywhere keeps every
    run loose, and their noise keeps it knowing little (nonconvex's tan poles; `COVER_CONFIG`)."""
    eps_min_factor: float = 1.0
    """Tightest tolerance, times ``eps_ref``: no run costs more than one at ``eps_ref``. The GP
    weighs each run by its known noise and averages neighbours, so a looser run is worth its price;
    with Algorithm 1's 0.2 the quadrotor@300 reached 0.18 % (GP) at a cost of 5,762 (19 a run)."""
    eps_max_factor: float = 5.0
    round_size: int = 10
    log_positive: bool = True
    """Regress ``log q`` for a QoI whose runs so far are all positive: the simulator's relative noise
    ``eps |q|`` is then the same ``eps`` everywhere, and a QoI such as the bar's ``sum(l_i / E_i)``,
    steep near small ``E``, is nearer the stationary process the kernel assumes. Mean and spread are
    mapped back by ``exp`` and the delta method (``sigma_q = q sigma_log``). Ours, not AK-MCS's.
    Chosen on seeds 100-103: bar2@100 1.47 % -> 0.82 % (3 of 4 seeds better), bar10@300 seeds
    100-101 14.64 % -> 14.87 % (one better, one worse). A QoI with a non-positive run so far is
    regressed as it is; one that changes sign but whose first runs are all positive is regressed in
    log until its first non-positive run, which changes that fit's path (nonconvex@150 seed 3 of
    0-9, the only such fit among the four sign-changing problems: 1.97 % -> 4.51 %). On seeds 0-9:
    bar2@100 2.23 -> 1.03 % (6 of 10 better; seed 9 8.98 -> 0.95 %), bar10@300 seeds 0-3, 8, 9
    16.80 -> 17.04 % (4 of 6 better; seed 8 16.58 -> 25.84 %)."""
    initial_fraction: float = 0.0
    """Ours, not AK-MCS's (``akmcs_cover``): a scrambled Sobol design of this share of the run budget
    (``ctx.budget_runs``; at least ``initial_design`` runs) replaces the uniform initial design,
    each point snapped to the pool (eq. 13). 0: ``initial_design`` uniform pool points."""
    explore_every: int = 0
    """Ours (``akmcs_cover``): after the initial design, every this-th run continues the Sobol
    sequence instead of taking the least ``U`` (0: never). AK-MCS scores a fixed Monte Carlo
    population and trusts the Kriging variance to send it to unexplored regions; a GP fitted to a few
    runs is confidently wrong about a mode it has not seen (multimodal, disjoint4), so a share of the
    runs keeps covering the box. These runs mostly get eq. 12's loosest tolerance (far from the
    regression's boundary, or where it knows little), so they cost about ``1 / eps_max_factor^2``."""
    sequential: bool = False
    """Ours (``akmcs_cover``): condition the processes on every run as it is taken in (the kernel's
    hyper-parameters kept between ``refit_every`` refits), as AK-MCS adds one point at a time; else
    only once a round, so a round's runs are the round's least ``U``, often side by side."""


class QoIAKMCSSampler(Sampler):
    """AK-MCS's ``U = |mu| / sigma`` on per-QoI Gaussian processes, with a regression-set tolerance."""

    name = "qoi_akmcs"
    adaptive = True

    def __init__(self, config: QoIAKMCSConfig = QoIAKMCSConfig()):
        self.config = config
        self.round_size = config.round_size

    def start(self, ctx) -> None:
        super().start(ctx)
        self.X_ = np.empty((0, ctx.dim))
        self.Q_ = None
        self.eps_ = np.empty(0)
        self.gps_ = None
        self._at_hyperfit = 0
        self.seed = int(ctx.rng.integers(2**31))  # of the Sobol sequence and the processes' optimizer
        self._envelope = None
        c = self.config
        budget = getattr(ctx, "budget_runs", None)
        # runs in the space-filling design before the first fit
        self.design_runs = max(c.initial_design, int(round(c.initial_fraction * budget)) if budget else 0)
        self._sobol = (qmc.Sobol(ctx.dim, scramble=True, seed=np.random.default_rng([self.seed, 1]))
                       if c.initial_fraction > 0 or c.explore_every > 0 else None)

    # ------------------------------------------------------------------ the regression
    def _fit(self) -> None:
        Q = self.Q_
        ok = np.all(np.isfinite(Q), axis=1)
        X, Q, eps = self.X_[ok], Q[ok], self.eps_[ok]
        log = positive_qois(Q) & self.config.log_positive
        fresh = self.gps_ is None or not np.array_equal(log, self.log_space_)  # a QoI's space changed: new kernel
        self.log_space_ = log  # per QoI: regressed as log q (`QoIAKMCSConfig.log_positive`)
        Y = np.where(log, np.log(np.where(log, Q, 1.0)), Q)
        self._mean, self._sd = Y.mean(axis=0), np.where(Y.std(axis=0) > 1e-12, Y.std(axis=0), 1.0)
        hyper = fresh or len(self.X_) - self._at_hyperfit >= self.config.refit_every
        gps = []
        for j in range(Q.shape[1]):
            # each run's known noise: (eps q)^2, or eps^2 for log q (Var log(q (1 + eps z)) ~ eps^2)
            noise = ((eps if log[j] else eps * np.abs(Q[:, j])) / self._sd[j]) ** 2 + 1e-8
            if hyper:
                kernel = self.gps_[j].kernel_ if not fresh else qoi_kernel(X.shape[1])
                gp = GaussianProcessRegressor(kernel, alpha=noise, n_restarts_optimizer=0, random_state=self.seed + j)
            else:
                gp = GaussianProcessRegressor(self.gps_[j].kernel_, alpha=noise, optimizer=None)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)  # an irrelevant input's scale at its bound
                gps.append(gp.fit(X, (Y[:, j] - self._mean[j]) / self._sd[j]))
        if hyper:
            self._at_hyperfit = len(self.X_)
        self.gps_ = gps

    def margin_posterior(self, x_unit) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation of the binding (least-mean) limit's margin at each input."""
        env = self._envelope
        mq, sq = self.qoi_posterior(x_unit, True)
        margins = env.margins(mq)  # (n, n_limits)
        idx = np.asarray(env._index)
        scale = np.array([lim.s for lim in env.limits])
        sig = sq[:, idx] / scale
        j = np.argmin(margins, axis=1)
        rows = np.arange(len(mq))
        return margins[rows, j], sig[rows, j]

    def regression_of_f_hat(self):
        """`regression` once the processes are fitted, else ``None`` (the bench's curve of its sign)."""
        return None if self.gps_ is None else self.regression

    def regression(self, x_unit) -> np.ndarray:
        """The posterior mean of ``f_hat`` (the least margin of the mean QoIs) at unit inputs."""
        return self._envelope.f_hat(self.qoi_posterior(x_unit, False)[0])

    def qoi_posterior(self, x_unit, with_sd: bool):
        """Posterior mean (and sd, else ``None``) of every QoI at unit inputs, back in the QoI's units."""
        mus, sds = [], []
        for j, gp in enumerate(self.gps_):
            if with_sd:
                m, s = gp.predict(x_unit, return_std=True)
            else:
                m, s = gp.predict(x_unit), 0.0
            m, s = m * self._sd[j] + self._mean[j], s * self._sd[j]
            if self.log_space_[j]:
                m = np.exp(m)
                s = m * s  # delta method
            mus.append(m)
            sds.append(s)
        return np.stack(mus, axis=1), (np.stack(sds, axis=1) if with_sd else None)

    # ------------------------------------------------------------------ the sampler interface
    def propose(self, n: int, ctx) -> np.ndarray:
        if self._sobol is not None:
            return self.propose_batch(n, ctx, np.empty((0, ctx.dim)))
        ctx.pool.ensure(n)
        if self.gps_ is None:
            return super().propose(n, ctx)
        sub = self._candidates(ctx)
        return ctx.pool.take(sub[np.argsort(self._u(ctx.pool.points[sub]), kind="stable")[:n]])

    def _candidates(self, ctx) -> np.ndarray:
        """Pool indices of the alive points scored for a proposal (a random subset)."""
        alive = ctx.pool.alive_indices()
        return ctx.rng.choice(alive, size=min(self.config.n_candidates, len(alive)), replace=False)

    def _u(self, x_unit) -> np.ndarray:
        """AK-MCS's ``U = |mu| / sigma`` of the binding margin at ``x_unit``: least where the sign is least sure."""
        mu, sig = self.margin_posterior(x_unit)
        return np.abs(mu) / np.maximum(sig, 1e-12)

    def propose_batch(self, n: int, ctx, pending) -> np.ndarray:
        """With a space-filling share (``initial_fraction``, ``explore_every``): run ``i`` (in
        submission order) continues the Sobol sequence during the initial design and every
        ``explore_every``-th run after it; the others take the least ``U`` of the alive candidates
        at least `pending_radius` from the runs in flight and those already chosen (the variance
        does not know of a run before its result is in)."""
        if self._sobol is None:
            return self.propose(n, ctx)
        c, out = self.config, []
        first = ctx.runs + len(pending)
        for j in range(n):
            i = first + j
            after = i - self.design_runs
            explore = after < 0 or self.gps_ is None or (c.explore_every > 0 and after % c.explore_every == c.explore_every - 1)
            if explore:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", UserWarning)  # balance properties need 2^m points; a prefix is fine
                    out.append(ctx.pool.snap(2.0 * self._sobol.random(1) - 1.0)[0])  # eq. 13
                continue
            ctx.pool.ensure(1)
            sub = self._candidates(ctx)
            pts = ctx.pool.points[sub]
            blockers = np.vstack([np.asarray(pending, float).reshape(-1, ctx.dim)] + [np.atleast_2d(x) for x in out])
            keep = far_from(pts, blockers, pending_radius(ctx.budget_runs or ctx.runs + n, ctx.dim))
            if keep.any():
                sub, pts = sub[keep], pts[keep]
            out.append(ctx.pool.take(sub[[int(np.argmin(self._u(pts)))]])[0])
        return np.asarray(out, float).reshape(-1, ctx.dim)

    def tolerance(self, x_unit, ctx) -> np.ndarray:
        c = self.config
        lo, hi = c.eps_min_factor * ctx.eps_ref, c.eps_max_factor * ctx.eps_ref
        if self.gps_ is None:
            return np.full(len(x_unit), hi)
        mu, sig = self.margin_posterior(x_unit)
        return np.clip(np.maximum(c.d_t * np.abs(mu), c.sigma_factor * sig), lo, hi)  # eq. 12, floored at sigma_m

    def critic_estimate(self, x_unit):
        if self.gps_ is None:
            return None
        return -np.abs(self.margin_posterior(x_unit)[0])

    def observe(self, x_unit, reward, eps, ctx) -> None:
        q = getattr(ctx, "last_qois", None)
        if q is None:
            raise RuntimeError("qoi_akmcs needs the QoIs of the runs in ctx.last_qois (set by training.algorithm1.run)")
        self._envelope = ctx.envelope
        self.X_ = np.vstack([self.X_, np.asarray(x_unit, float)])
        self.Q_ = np.asarray(q, float) if self.Q_ is None else np.vstack([self.Q_, q])
        self.eps_ = np.concatenate([self.eps_, np.asarray(eps, float)])
        if self.config.sequential and len(self.X_) >= self.design_runs:
            self._fit()

    def end_round(self, ctx) -> None:
        fitted = self.config.sequential and self.gps_ is not None and len(self.X_) >= self.design_runs
        if len(self.X_) >= self.design_runs and not fitted:
            self._fit()


#: ``akmcs_cover``: qoi_akmcs with a space-filling share (ours; see the three fields' notes) and eq.
#: 12's tolerance with no sigma floor, bounded to [eps_ref, 2 eps_ref]. The share was chosen on
#: seeds 100-102 (mean misclassification of the shipped model, %): a larger one (initial 0.3, every
#: 3rd) multimodal 6.60 (seed 101 never tightened a run: 16.35 % at a cost of 6), disjoint4 1.54,
#: bar2 0.96. The loosest tolerance is 2 eps_ref, not 5: looser runs are cheaper but their noise
#: costs the regression more than the runs they buy (seeds 0-9 with the floor at half sigma_m: 2
#: against 5, bar2@100 0.60 against 0.64, nonconvex@150 1.27 against 1.43, multimodal@150 0.57
#: against 0.70, disjoint4@300 0.61 against 0.67, quadrotor@300 0.58 against 0.75, bar10@300 5.71
#: against 6.49; with 5 and the runs uncapped, stopped at 2's cost, the quadrotor's seeds 0-2 ended
#: at 0.78, 1.24 and 1.48 % against 0.42, 0.70 and 0.57 %, bar10's seeds 0-3 at 6.59 % against
#: 5.70 %, and disjoint4's seeds 0-4 a little better, 0.60 % against 0.65 %). The floor at half
#: ``sigma_m`` loosened every run where the regression is unsure, which nonconvex's tan poles make
#: it everywhere (median run at 1.1-2 eps_ref): the same runs' QoIs at their truth, at the same
#: tolerances, gave its GP 0.40-0.86 % against 1.31-1.51 % (seeds 0-2). Without the floor (nonconvex
#: tuning seeds 100-102: 0.77 / 1.20 / 0.66 against 1.02 / 0.95 / 1.15), seeds 0-9 against the floor
#: at half sigma_m: nonconvex 0.97 ± 0.16 against 1.27 ± 0.24 (8 better) at 1.41x the monte_carlo
#: cost (113 against 80), disjoint4 0.555 against 0.610 (8 better, one worse) at 1.65x (220 against
#: 133), multimodal 0.53 against 0.57 (5 better, 5 worse) at 1.22x, the quadrotor's fits identical
#: (the floor never bound there), bar2 0.67 against 0.60 (4 worse, one better, the cost the same),
#: bar10 5.18 against 5.25 (7 better) at 1.05x.
COVER_CONFIG = QoIAKMCSConfig(initial_fraction=0.2, explore_every=5, sequential=True, sigma_factor=0.0, eps_max_factor=2.0)


class QoIAKMCSCoverSampler(QoIAKMCSSampler):
    """``qoi_akmcs`` that also covers the box: a Sobol initial design of a share of the budget, a
    Sobol run every ``explore_every`` runs, the processes conditioned on every run (`COVER_CONFIG`)."""

    name = "akmcs_cover"

    def __init__(self, config: QoIAKMCSConfig = COVER_CONFIG):
        super().__init__(config)


#: ``akmcs_fixed``: ``akmcs_cover`` with no adaptive tolerance, every run at ``eps_ref``
#: (``eps_max_factor`` 1 = ``eps_min_factor``). Measured on seeds 0-9, sigma0 0.05, the
#: shipped model's mean misclassification in %, against ``akmcs_cover`` on the same seeds: bar2@100
#: 0.68 against 0.67, nonconvex@150 1.52 against 0.97 (seed 1 6.26: the label SVM shipped on a
#: near tie of the held-out agreement, 0.946 against the regression's 0.941), multimodal@150 0.40
#: against 0.53, disjoint4@300 0.54 against 0.56, quadrotor@300 0.49 against 0.58, bar10@300 5.25
#: (before the wider kernels' points) against 5.18. Under ``monte_carlo`` its cost is its run count,
#: 1.2-1.4x ``akmcs_cover``'s (76 on bar2, 113 nonconvex, 114 multimodal, 220 disjoint4, 231
#: quadrotor, 242 bar10), so there the adaptive one buys more runs for the same cost. Under
#: ``iterative`` (`training.problem.cost_of`) a looser run costs one all the same, the two cost their
#: run counts, and this one is the more accurate on three of the six problems.
FIXED_CONFIG = replace(COVER_CONFIG, eps_max_factor=1.0)


class QoIAKMCSFixedSampler(QoIAKMCSCoverSampler):
    """``akmcs_cover`` with every run at ``eps_ref`` (`FIXED_CONFIG`)."""

    name = "akmcs_fixed"

    def __init__(self, config: QoIAKMCSConfig = FIXED_CONFIG):
        super().__init__(config)
