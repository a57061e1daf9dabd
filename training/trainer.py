"""The outer loop of Algorithm 1, shared by every sampler: propose, run, observe, refit the SVM.

One story, in the paper's order (Algorithm 1):

    pool <- GenerateSamples(A)                           line 3
    while SVM not converged and budget left:             line 4
        for the sampler's inner loop:                    lines 5-18
            a   <- sampler.propose()  (actor + eq. 13 for sac)
            eps <- sampler.tolerance(a)  (eq. 12 for the adaptive ones)
            y   <- SimulationRun(a, eps)                 line 10 (on an Executor, batched)
            r   <- -|f_hat(y)|                           line 11, eq. 11
            sampler.observe(a, r, eps)                   lines 12-17
        SVM <- TrainClassifier(all runs, eps)            line 19
        sampler.end_round()   (eq. 14 for sac)           lines 20-21

Convergence (line 4): the share of a fixed check set whose predicted class changed since the last
refit stays below ``converge_tol`` for ``converge_patience`` refits; or the run/cost budget is
spent. Every run's noise comes from its own seeded stream (seed, run index), so results do not
depend on the executor or on how runs are batched.
"""

from __future__ import annotations

import concurrent.futures as cf
import warnings
from dataclasses import asdict, dataclass, field

import numpy as np

from mavguard.model import CriticParams, EnvelopeModel

from .pool import CandidatePool
from .problems import Problem, RunResult, cost_of
from .samplers import Sampler
from .sac import SACConfig, StatelessSAC
from .svm import ConstantClassifier, SVMConfig, fit_svm, label_flip_prob, svm_params


@dataclass(frozen=True)
class TrainConfig:
    """What a fit is asked to do."""

    budget_runs: int = 100
    """Stop after this many simulation runs."""
    budget_cost: float | None = None
    """Stop once the total cost reaches this (units of one run at eps_ref)."""
    eps_ref: float = 0.05
    """Reference tolerance sigma0 of the fixed-tolerance samplers (--noise)."""
    pool_size: int = 20_000
    """Candidate pool size (Algorithm 1, line 3)."""
    check_size: int = 2_000
    """Fixed uniform check set for the class-change convergence rule."""
    converge_tol: float = 0.0
    """Stop when at most this share of the check set changes class between refits (0: budget only)."""
    converge_patience: int = 3
    """... for this many consecutive refits."""
    batch: int = 1
    """Runs proposed at once (set to the executor's width to keep it busy)."""
    svm: SVMConfig = field(default_factory=SVMConfig)
    sampler_convergence: bool = True
    """Also stop when the sampler's own convergence rule says so (``Sampler.converged``; only
    ``basudhar_missoum`` has one, CODES's exponential fit of its class-change rates)."""
    critic_folds: int = 3
    """K of the K-fold cross-validation that estimates the shipped critic's error (eq. 16-17,
    Theorem 2); below 2, or with fewer than 2 K runs, the in-sample error is all there is."""
    critic_steps: int = 3000
    """Gradient steps for the post-hoc critic of samplers that train none themselves."""
    shipped_critic: str = "qoi"
    """The critic the model file carries for the daemon: ``qoi`` (ours: an MLP regression of the
    QoIs, ``rbar = -|f_hat(q)|`` by the known limits; see `qoi_critic`) or ``reward`` (the paper's
    ``Q_theta``: the SAC sampler's own critic, or a post-hoc one for samplers without)."""

    def __post_init__(self):
        if self.shipped_critic not in ("qoi", "reward"):
            raise ValueError(f"shipped_critic {self.shipped_critic!r} is not 'qoi' or 'reward'")


@dataclass
class Context:
    """What samplers may look at: the pool, the current classifier, the data so far."""

    dim: int
    pool: CandidatePool
    rng: np.random.Generator
    eps_ref: float
    classifier: object = None
    runs: int = 0
    n_classes_seen: int = 0
    last_f_hat: np.ndarray | None = None


@dataclass
class History:
    x_unit: list = field(default_factory=list)
    qois: list = field(default_factory=list)
    f_hat: list = field(default_factory=list)
    eps: list = field(default_factory=list)
    cost: list = field(default_factory=list)
    rbar_before: list = field(default_factory=list)
    refits: list = field(default_factory=list)  # (runs, cost, changed_share)

    def arrays(self):
        return (np.asarray(self.x_unit), np.asarray(self.f_hat), np.asarray(self.eps), np.asarray(self.cost))


@dataclass
class FitResult:
    model: EnvelopeModel
    history: History
    classifier: object
    runs: int
    cost: float


#: Rewards are clipped here: a margin of 5 (five times a limit away) says "far from the boundary"
#: as well as one of 5,000 does, and a pole of tan() (nonconvex) must not swamp the normalization.
REWARD_FLOOR = -5.0


def reward_of(f_hat) -> np.ndarray:
    """eq. 11, ``r = -|f_hat|``, floored at ``REWARD_FLOOR``; a NaN QoI is as far as it gets."""
    return np.maximum(-np.abs(np.nan_to_num(np.asarray(f_hat, float), nan=np.inf)), REWARD_FLOOR)


def _run_batch(problem: Problem, a: np.ndarray, eps: np.ndarray, seeds, executor) -> RunResult:
    if executor is None:
        results = [problem.run(a[i:i + 1], eps[i:i + 1], np.random.default_rng(s)) for i, s in enumerate(seeds)]
    else:
        futs = [executor.submit(problem.run, a[i:i + 1], eps[i:i + 1], np.random.default_rng(s)) for i, s in enumerate(seeds)]
        results = [f.result() for f in futs]
    return RunResult(np.concatenate([r.qois for r in results]), np.concatenate([r.cost for r in results]))


def fit(problem: Problem, sampler: Sampler, config: TrainConfig = TrainConfig(), seed: int = 0,
        executor: cf.Executor | None = None, progress=None) -> FitResult:
    """Train an envelope model on ``problem`` with ``sampler`` (Algorithm 1 for ``sac``)."""
    root = np.random.SeedSequence(seed)
    pool_ss, sampler_ss, check_ss = root.spawn(3)
    ctx = Context(problem.dim, CandidatePool(problem.dim, config.pool_size, np.random.default_rng(pool_ss)),
                  np.random.default_rng(sampler_ss), config.eps_ref)
    check = np.random.default_rng(check_ss).uniform(-1, 1, size=(config.check_size, problem.dim))
    hist = History()
    sampler.start(ctx)
    total_cost, last_labels, calm = 0.0, None, 0

    def budget_left() -> int:
        left = config.budget_runs - ctx.runs
        if config.budget_cost is not None and total_cost >= config.budget_cost:
            return 0
        return left

    while budget_left() > 0:  # line 4
        for _ in range(max(1, sampler.round_size // config.batch)):  # lines 5-18
            n = min(config.batch, budget_left())
            if n <= 0:
                break
            x = sampler.propose(n, ctx)
            eps = sampler.tolerance(x, ctx)
            rbar = sampler.critic_estimate(x)
            seeds = [[seed, 7, ctx.runs + i] for i in range(n)]
            res = _run_batch(problem, problem.box.from_unit(x), eps, seeds, executor)  # line 10
            f_hat = problem.envelope.f_hat(res.qois)
            reward = reward_of(f_hat)  # eq. 11
            for i in range(n):
                hist.x_unit.append(x[i]); hist.qois.append(res.qois[i]); hist.f_hat.append(f_hat[i])
                hist.eps.append(eps[i]); hist.cost.append(res.cost[i])
                hist.rbar_before.append(np.nan if rbar is None else rbar[i])
            ctx.runs += n
            total_cost += float(res.cost.sum())
            ctx.last_f_hat = f_hat  # signed margins of this batch, for samplers that regress them
            sampler.observe(x, reward, eps, ctx)
        X, F, E, _ = hist.arrays()
        valid = np.nan_to_num(F, nan=-1.0) >= 0
        ctx.n_classes_seen = len(np.unique(valid))
        p_wrong = label_flip_prob(problem.envelope, np.asarray(hist.qois), E) if config.svm.weighting == "flip" else None
        svc = fit_svm(X, valid, E, config.eps_ref, config.svm, p_wrong=p_wrong)  # line 19
        ctx.classifier = svc if svc is not None else ConstantClassifier(1 if valid.all() else -1)
        sampler.end_round(ctx)  # lines 20-21
        labels = ctx.classifier.decision_function(check) >= 0
        changed = 1.0 if last_labels is None else float(np.mean(labels != last_labels))
        last_labels = labels
        hist.refits.append((ctx.runs, total_cost, changed))
        if progress is not None:
            progress(ctx.runs, total_cost, changed, ctx.classifier)
        calm = calm + 1 if changed <= config.converge_tol else 0
        if config.converge_tol > 0 and calm >= config.converge_patience:
            break
        if config.sampler_convergence and sampler.converged:
            break

    X, F, _, _ = hist.arrays()
    sac = getattr(sampler, "sac", None)
    if config.shipped_critic == "reward" and sac is not None:  # the paper's: the SAC's own Q_theta
        critic = CriticParams.from_export(sac.export_critic())
    else:  # samplers without a critic still ship one: the daemon needs rbar(a)
        critic = _fit_critic(X, np.asarray(hist.qois, float), reward_of(F), problem, seed, config)
    model = _build_model(problem, sampler, config, seed, hist, ctx.classifier, critic, total_cost)
    return FitResult(model, hist, ctx.classifier, ctx.runs, total_cost)


def _fit_critic(X: np.ndarray, Q: np.ndarray, r: np.ndarray, problem: Problem, seed: int, config: TrainConfig) -> CriticParams:
    """The shipped critic's recipe, fitted to the runs ``X`` (QoIs ``Q``, rewards ``r``); the
    K-fold error estimate refits it without each fold."""
    if config.shipped_critic == "qoi":
        return qoi_critic(X, Q, problem.envelope, seed)
    return CriticParams.from_export(_posthoc_critic(X, r, problem.dim, seed, config.critic_steps).export_critic())


def _posthoc_critic(X: np.ndarray, r: np.ndarray, dim: int, seed: int, steps: int) -> StatelessSAC:
    """A critic fitted to the runs ``(X, r)`` in about ``steps`` gradient steps."""
    sac = StatelessSAC(dim, SACConfig(steps_per_sample=max(1, steps // max(1, len(X)))), seed=seed)
    sac.observe(X, r)  # steps_per_sample * len(X) ~ steps
    return sac


MIN_STAT_RUNS = 30
"""Fewest runs at or below eps_ref for the critic's error statistics to be taken from them alone."""

QOI_HIDDEN = (64, 64)
QOI_ACTIVATION = "tanh"
QOI_ALPHA = 1.0
"""L2 penalty of the QoI regression. Tuned on 300 uniform noisy quadrotor runs against the noise-free
truth (mean / q95 / max reward error): 1e-4 0.055 / 0.145 / 0.36 (it interpolates the noise), 1.0
0.020 / 0.065 / 0.24, 3.0 0.064 / 0.23 / 0.54 (it smooths the limits away)."""


def qoi_critic(X: np.ndarray, Q: np.ndarray, envelope, seed: int, hidden=QOI_HIDDEN) -> CriticParams:
    """Ours, beyond the paper: a critic that estimates the QoIs, not the reward.

    The paper's critic regresses ``r = -|f_hat|`` directly (eq. 11). That target has a kink on
    the boundary, the one place the daemon's certificate (Theorem 2) needs it exact, and folds
    both sides onto one: a 300-run quadrotor critic is ~0.2 off held out, which leaves nothing
    certifiable. The QoIs themselves are smooth (the quadrotor's are the Euler rates and
    ``p = phi_dot - psi_dot sin(theta)``), so an MLP regression of them, standardized, with the
    known limits applied afterwards (``rbar = -|f_hat(q)|``), learns from the same runs what the
    reward critic cannot. L-BFGS on the full batch: deterministic for a seed, a few seconds.
    Runs whose QoIs are not finite are left out (they have no value to regress). ``envelope``
    holds the limits.
    """
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.neural_network import MLPRegressor

    ok = np.all(np.isfinite(Q), axis=1)
    Xo, Qo = X[ok], Q[ok]
    if len(Xo) < 2:
        raise ValueError(f"a QoI critic needs at least 2 runs with finite QoIs, got {len(Xo)}")
    mean = Qo.mean(axis=0)
    scale = Qo.std(axis=0)
    scale = np.where(scale > 1e-12, scale, 1.0)
    reg = MLPRegressor(hidden_layer_sizes=tuple(hidden), activation=QOI_ACTIVATION, solver="lbfgs", alpha=QOI_ALPHA,
                       max_iter=2000, tol=1e-7, random_state=int(seed) % (2**32))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # the iteration cap is the budget
        target = (Qo - mean) / scale
        reg.fit(Xo, target[:, 0] if target.shape[1] == 1 else target)  # one QoI: sklearn wants a 1-d target
    layers = [(np.asarray(w, float).T.copy(), np.asarray(b, float).copy()) for w, b in zip(reg.coefs_, reg.intercepts_)]
    return CriticParams([layers], QOI_ACTIVATION, mean, scale, "qoi", envelope)


def _critic_rewards(critic: CriticParams, X: np.ndarray) -> np.ndarray:
    """The shipped critic's estimate of each run's reward (a QoI critic's floored as the runs' are)."""
    rbar = critic.reward(X)
    return reward_of(rbar) if critic.output == "qoi" else rbar


def error_stats(r: np.ndarray, rbar: np.ndarray, eps: np.ndarray) -> dict:
    """Critic error statistics for the fault detector (eq. 16-17).

    ``mean_weighted_err`` is eq. 17's ``sum(err_i / eps_i) / N``; ``mean_err`` and ``sigma_err``
    are the plain error's mean and spread (the paper's N(mean, sigma_err) model, with which
    ``d_e = k * sigma_err``); ``r_err_max`` is Theorem 2's maximum error seen in training.
    """
    err = np.abs(np.asarray(r) - np.asarray(rbar))
    ok = np.isfinite(err)
    err, eps = err[ok], np.asarray(eps)[ok]
    if err.size == 0:
        return {"n": 0}
    return {
        "n": int(err.size),
        "mean_err": float(err.mean()),
        "sigma_err": float(err.std()),
        "r_err_max": float(err.max()),
        "q95_err": float(np.quantile(err, 0.95)),
        "mean_weighted_err": float(np.mean(err / eps)),
        "sigma_weighted_err": float(np.std(err / eps)),
    }


def cross_validated_rewards(hist: History, problem: Problem, seed: int, config: TrainConfig) -> np.ndarray | None:
    """Each run's reward as predicted by a critic fitted without it (K-fold, the shipped critic's
    recipe), or ``None`` with too few runs. A critic fitted to a few hundred runs in six dimensions
    all but interpolates them (the quadrotor's reward critic is ~0.005 off in sample against ~0.15
    held out), so only held-out errors say how far Theorem 2 and the fault cutoff may trust it."""
    X, F, _, _ = hist.arrays()
    Q = np.asarray(hist.qois, float)
    n, folds = len(X), config.critic_folds
    if folds < 2 or n < 2 * folds:
        return None
    r = reward_of(F)
    perm = np.random.default_rng([seed, 11]).permutation(n)
    pred = np.empty(n)
    for k in range(folds):
        test = perm[k::folds]
        train = np.setdiff1d(perm, test)
        critic = _fit_critic(X[train], Q[train], r[train], problem, seed + 1 + k, config)
        pred[test] = _critic_rewards(critic, X[test])
    return pred


def _build_model(problem, sampler, config, seed, hist, classifier, critic, total_cost) -> EnvelopeModel:
    X, F, E, C = hist.arrays()
    r = reward_of(F)
    rbar = _critic_rewards(critic, X)
    cv = cross_validated_rewards(hist, problem, seed, config)
    # what the daemon reads (Theorem 2's bound, eq. 17's cutoff) is the held-out error when there is
    # one. It is measured against the observed, noisy rewards, so it errs on the safe side -- by
    # far, for runs whose own noise dwarfs the critic's error: the adaptive samplers run far from
    # the boundary at up to 5 eps_ref (quadrotor sac@300: |observed - true| 0.10 on those runs,
    # against the QoI critic's held-out 0.026). So the statistics come from the runs at or below
    # the reference tolerance when there are enough of them (near the boundary, where the
    # certificate is decided), else from all runs.
    held = rbar if cv is None else cv
    low = E <= config.eps_ref * (1.0 + 1e-9)
    use = low if low.sum() >= max(MIN_STAT_RUNS, 2 * config.critic_folds) else np.ones(len(E), bool)
    stats = error_stats(r[use], held[use], E[use])
    stats["source"] = "in_sample" if cv is None else f"{config.critic_folds}-fold"
    stats["runs_used"] = "all" if use.all() else "eps <= eps_ref"
    stats["all_runs"] = error_stats(r, held, E)
    stats["in_sample"] = error_stats(r, rbar, E)
    before = np.asarray(hist.rbar_before, float)
    stats["before_run"] = error_stats(r, before, E)  # out-of-sample: the estimate that set eps
    cfg = asdict(config)
    meta = {
        "problem": problem.name,
        "sampler": sampler.name,
        "seed": int(seed),
        "runs": int(len(X)),
        "cost": float(total_cost),
        "cost_monte_carlo": float(cost_of(E, config.eps_ref, "monte_carlo").sum()),
        "cost_iterative": float(cost_of(E, config.eps_ref, "iterative").sum()),
        "eps_ref": config.eps_ref,
        "train_config": cfg,
        "refits": [list(map(float, t)) for t in hist.refits],
    }
    return EnvelopeModel(problem.box, problem.envelope, svm_params(classifier, X, F >= 0), critic, stats, meta)
