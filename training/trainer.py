"""A fit: Algorithm 1's loop (`training.algorithm1.run`), then the critic the model ships and its
error statistics (eq. 16-17, Theorem 2), written into an `EnvelopeModel`.

The loop chooses and runs the inputs and refits the SVM; what happens after it is ours: a critic
for the daemon's ``rbar(a)`` (the SAC's own ``Q_theta``, or a regression of the QoIs: `qoi_critic`),
its held-out error by K-fold cross-validation, and the metadata of the model file.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import asdict, dataclass

import numpy as np

from mavguard.errors import SimulatorError
from mavguard.model import CriticParams, EnvelopeModel

from .algorithm1 import REWARD_FLOOR, History, TrainConfig, reward_of, run
from .certification import at_reference, certification_bound
from .classifier import (IntersectionSVC, ScaledSVC, cell_volumes, choose_source, fit_intersection, fit_to_regression,
                         margin_gp, positive_qois, qoi_gp, qoi_groups)
from .distill import DistillConfig, distill_data
from .executors import RunPool, in_threads
from .gp_kernels import additive_kernel, qoi_kernel
from .journal import Journal
from .problem import Problem, cost_of
from .sac import SACConfig, StatelessSAC
from .sampler import Sampler
from .svm import ConstantClassifier, fit_svm, label_flip_prob, svm_params


@dataclass
class FitResult:
    """A fitted model and how it was reached."""

    model: EnvelopeModel
    history: History
    classifier: object
    runs: int
    cost: float


def fit(problem: Problem, sampler: Sampler, config: TrainConfig = TrainConfig(), seed: int = 0,
        executor: RunPool | None = None, progress=None, journal: Journal | None = None, threads: int = 1,
        fitting=None) -> FitResult:
    """Train an envelope model on ``problem`` with ``sampler`` (Algorithm 1 for ``sac``), running
    up to ``config.batch`` runs at once on ``executor``, journaled to ``journal`` (see `run`).
    The fits after the runs (the shipped critic, the runs' GP, the K-fold models) run on up to
    ``threads`` threads at once (`in_threads`); the model does not depend on how many.
    ``fitting(done, total)``, if given, is called as each of them finishes (the last is the shipped SVM).

    BLAS runs one thread throughout (ours): OpenBLAS's sums depend on its thread count, so a model
    fitted with a second one differs in the last digits, and L-BFGS then takes another path. With
    one, the model is the same whatever the cores and ``threads`` (the bench's workers ran so
    already; a CPU with other BLAS kernels can still differ), and it is faster: the matrices are
    small, and BLAS threads waiting for a core cost more than they save (quadrotor sac@300, 2 cores:
    79 s with two BLAS threads, 62 s with one, 47 s with two fits at a time; at 400 runs 123 s
    against 90 s, the median of three each).
    """
    with one_blas_thread():
        return _fit(problem, sampler, config, seed, executor, progress, journal, threads, fitting)


def one_blas_thread():
    """A context in which BLAS runs one thread (`fit`'s docstring says why; `training.refine` refits so too)."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


def _fit(problem, sampler, config, seed, executor, progress, journal, threads, fitting) -> FitResult:
    fitting = fitting or (lambda done, total: None)
    loop = run(problem, sampler, config, seed, executor, progress, journal)
    hist = loop.history
    if len(hist.x_unit) < 2:  # every run failed, or the budget left one: nothing to fit a model to
        raise SimulatorError(f"only {len(hist.x_unit)} of the budget's {config.budget_runs} runs returned a result: "
                             "a model needs at least 2 (the journal and the warnings say why each run failed)")
    X, F, E, _ = hist.arrays()
    sac = getattr(sampler, "sac", None)
    # shared with the classifier and the sign gate
    gate_on_all = config.sign_gate and len(X) <= SIGN_GATE_MAX_RUNS
    distilled = config.shipped_critic == "qoi_distilled"
    own = config.shipped_critic == "reward" and sac is not None  # the paper's: the SAC's own Q_theta

    def runs_gp():
        return _runs_gp(hist, seed, config) if distilled or gate_on_all else None

    def shipped_critic(gp=None):  # samplers without a critic still ship one: the daemon needs rbar(a)
        if own:
            return CriticParams.from_export(sac.export_critic())
        return _fit_critic(X, np.asarray(hist.qois, float), reward_of(F), problem, seed, config, eps=E, gp=gp)

    plan = _cv_plan(hist, problem, seed, config)
    head = [runs_gp] if distilled else [runs_gp, shipped_critic]  # a distilled critic is fitted to the runs' GP
    tasks = head + ([] if plan is None else plan[0])
    total = len(tasks) + 1
    fitting(0, total)
    done = in_threads(tasks, threads, lambda k: fitting(k, total))
    gp = done[0]
    critic = shipped_critic(gp) if distilled else done[1]
    cv = None if plan is None else plan[1]
    classifier, report = loop.classifier, {"kind": "paper"}
    if config.classifier == "regression":
        classifier, report = _regression_classifier(problem, config, seed, hist, loop.classifier, critic, cv, gp, threads)
    fitting(total, total)
    model = _build_model(problem, sampler, config, seed, hist, classifier, critic, loop.cost, cv,
                         heldout_misclassified(cv, report, F))
    model.meta["classifier"] = report
    attach_sign_gate(model, X, np.asarray(hist.qois, float), E, seed, config, gp)
    return FitResult(model, hist, classifier, loop.runs, loop.cost)


SIGN_GATE_MAX_RUNS = 600
"""Most runs a sign gate is conditioned on. Its file part and the daemon's cost per input grow as
the square of its runs (``L^-1`` per QoI: 2.2 MB and about 0.1 ms at the quadrotor's 300); beyond
this a seeded random subset is taken (a process on fewer runs is less sure: it refuses more, not less)."""


def attach_sign_gate(model: EnvelopeModel, X, Q, E, seed: int, config: TrainConfig, gp=None) -> None:
    """Give ``model`` its sign gate (`mavguard.sign_gate`): `qoi_gp`'s ``gp`` source on its runs
    ``X, Q, E`` (``gp``, if already fitted on all of them), on at most `SIGN_GATE_MAX_RUNS`, where
    ``config.sign_gate`` asks for one; and say so in its metadata."""
    if not config.sign_gate:
        model.meta["sign_gate"] = None
        return
    ok = np.flatnonzero(np.all(np.isfinite(Q), axis=1))
    if len(ok) > SIGN_GATE_MAX_RUNS:
        ok, gp = np.sort(np.random.default_rng([seed, 23]).choice(ok, SIGN_GATE_MAX_RUNS, replace=False)), None
    if gp is None:
        gp = qoi_gp(X[ok], Q[ok], E[ok], seed, config.regression_svm.gp_restarts)
    model.gate = gp.sign_gate(config.sign_gate_k, config.sign_gate_sure_k)
    model.gate.envelope = model.envelope
    model.meta["sign_gate"] = {"k": model.gate.k, "sure_k": model.gate.sure_k, "runs": int(len(model.gate.inputs)),
                               "source": "gp"}


GP_SOURCES = {"gp": (qoi_kernel, False, None), "gp_additive": (additive_kernel, False, 0), "gp_log": (qoi_kernel, True, None)}
"""Each regression source that is `qoi_gp`: its kernel (`training.gp_kernels`), whether it
regresses the QoIs whose runs are all positive in log (`positive_qois`), and its random restarts
(``None``: ``config.regression_svm.gp_restarts``). The warped additive kernel has four
hyper-parameters per input, and a random start among them was not the better one: bar10's runs
of four akmcs_cover@300 fits (exponents then in (0.2, 5)), the sign misclassified with one restart
3.46 / 2.77 / 2.81 / 2.89 %, with none 3.46 / 2.69 / 2.81 / 2.89 %, at about a third of the time
(quadrotor, 200 runs: 28 s against 10 s, the unwarped sum 7 s with one restart)."""


def _gp_source(name: str, X, Q, E, seed: int, config: TrainConfig, positive: np.ndarray):
    """`qoi_gp` of source ``name`` (`GP_SOURCES`) on the runs ``X, Q, E``; ``positive``: the QoIs
    positive on all runs (`positive_qois`), which a source in log regresses as ``log q``."""
    kernel, in_log, restarts = GP_SOURCES[name]
    restarts = config.regression_svm.gp_restarts if restarts is None else restarts
    return qoi_gp(X, Q, E, seed, restarts, kernel=kernel, log=positive if in_log else None)


def _runs_gp(hist: History, seed: int, config: TrainConfig, name: str = "gp"):
    """`_gp_source` on all runs (the ``gp`` source by default; `_regression_classifier`)."""
    X, _, E, _ = hist.arrays()
    Q = np.asarray(hist.qois, float)
    return _gp_source(name, X, Q, E, seed, config, positive_qois(Q))


def _regression_classifier(problem, config, seed, hist, label_svm, critic, cv, gp=None, threads: int = 1):
    """`training.classifier`'s SVM fitted to a regression of the QoIs: the best of
    ``config.regression_svm.sources`` (the QoI critic, a Gaussian process per QoI, one per limit of
    its bounded margin, an additive one per QoI, one of the positive QoIs' logs) on the held-out
    runs, for every sampler, provided its held-out sign agrees with the runs' labels at least as
    well as the label SVM's held-out prediction does, each run weighted by its share of the box; else the label SVM
    (`training.classifier.choose_source`). The regressions are ranked by their held-out error of
    ``f_hat`` (`heldout_margin_error`), which, unlike the share of agreeing labels, has the runs'
    label noise only in a constant offset. With limits on two or more QoIs the regression's
    margins are fitted one QoI at a time and the intersection ships (`fit_intersection`,
    ``config.regression_svm.per_qoi``, on ``threads`` threads). ``gp``: `_runs_gp` if already
    fitted. Returns the classifier and what decided (for the model's metadata)."""
    report = {"kind": "paper", "requested": "regression"}
    regs = {} if cv is None else cv.get("regressions", {})
    if not regs or isinstance(label_svm, ConstantClassifier):
        report["why"] = ("one class seen" if isinstance(label_svm, ConstantClassifier) else
                         "too few runs to judge held out" if cv is None else
                         "no regression of the QoIs among the sources (the shipped critic regresses the reward or is distilled)")
        return label_svm, report
    X, F, E, _ = hist.arrays()
    Q = np.asarray(hist.qois, float)
    weight = np.maximum(1.0 - 2.0 * label_flip_prob(problem.envelope, Q, E), 0.0)
    volume = cell_volumes(X, np.random.default_rng([seed, 17]))
    best, decided = choose_source(regs, cv["svm_valid"], F, weight, volume)
    report.update(decided)
    if best is None:
        report["why"] = "the label SVM agrees better with the held-out runs, weighted by their share of the box"
        return label_svm, report
    env = problem.envelope
    rng, groups = np.random.default_rng([seed, 13]), qoi_groups(env)
    warps = {}  # each QoI's input warp, where its regression learned one (`gp_additive`): its SVM is fitted in it
    if best in GP_SOURCES:
        g = gp if best == "gp" and gp is not None else _runs_gp(hist, seed, config, best)
        margins = (lambda x: env.margins(g(x)))
        warps = {q: w for q, _ in groups if (w := g.warp(env.qois.index(q))) is not None}
    elif best == "gp_margin":
        margins = margin_gp(X, Q, E, env, seed, config.regression_svm.gp_restarts, per_limit=True)
    else:
        margins = (lambda x: env.margins(critic.qois(x)))
    if config.regression_svm.per_qoi and len(groups) > 1:
        fitted = fit_intersection(margins, groups, problem.dim, rng, config.regression_svm, warps, threads)
    else:  # one SVM of every limit: a warp only where one QoI is constrained
        fitted = fit_to_regression(lambda x: margins(x).min(axis=-1), problem.dim, rng, config.regression_svm,
                                   warps.get(groups[0][0]) if len(groups) == 1 else None)
    if fitted is None:
        report["why"] = "the regression sees one class only"
        return label_svm, report
    report.update(kind="regression", **fitted.report())
    return fitted, report


def heldout_misclassified(cv, report: dict, F) -> np.ndarray | None:
    """The runs that the shipped classifier's held-out stand-in puts on the other side of their
    observed label: the chosen regression's K-fold sign for an SVM fitted to it, else the label
    SVM's K-fold prediction."""
    if cv is None:
        return None
    regs = cv.get("regressions", {})
    source = report.get("source")
    valid = (np.nan_to_num(regs[source], nan=-1.0) >= 0 if report.get("kind") == "regression" and source in regs
             else np.asarray(cv["svm_valid"], bool))
    return valid != (np.nan_to_num(F, nan=-1.0) >= 0)


def _fit_critic(X: np.ndarray, Q: np.ndarray, r: np.ndarray, problem: Problem, seed: int, config: TrainConfig,
                eps: np.ndarray | None = None, gp=None) -> CriticParams:
    """The shipped critic's recipe, fitted to the runs ``X`` (QoIs ``Q``, rewards ``r``, tolerances
    ``eps``: ``qoi_distilled`` needs them for its GP, or the fitted ``gp`` of these runs); the
    K-fold error estimate refits it without each fold. ``qoi`` regresses ``Q`` saturated at the
    reward floor (`saturated_qois`)."""
    if config.shipped_critic == "qoi":
        return qoi_critic(X, saturated_qois(Q, problem.envelope), problem.envelope, seed, max_iter=config.critic_iters)
    if config.shipped_critic == "qoi_distilled":
        if gp is None:
            if eps is None:
                raise ValueError("a distilled critic needs the runs' tolerances (eps) for its Gaussian process")
            gp = qoi_gp(X, Q, eps, seed, config.regression_svm.gp_restarts)
        return distilled_critic(gp, X, problem.envelope, seed, config.distill)
    return CriticParams.from_export(_posthoc_critic(X, r, problem.dim, seed, config.critic_steps).export_critic())


def _posthoc_critic(X: np.ndarray, r: np.ndarray, dim: int, seed: int, steps: int) -> StatelessSAC:
    """A critic fitted to the runs ``(X, r)`` in about ``steps`` gradient steps (the critic only:
    nothing reads this SAC's policy)."""
    sac = StatelessSAC(dim, SACConfig(steps_per_sample=max(1, steps // max(1, len(X)))), seed=seed)
    sac.observe(X, r, actor=False)  # steps_per_sample * len(X) ~ steps
    return sac


MIN_STAT_RUNS = 30
"""Fewest runs at or below eps_ref for the critic's error statistics to be taken from them alone."""

QOI_HIDDEN = (64, 64)
QOI_ACTIVATION = "tanh"
QOI_ALPHA = 1.0
"""L2 penalty of the QoI regression. Tuned on 300 uniform noisy quadrotor runs against the noise-free
truth (mean / q95 / max reward error): 1e-4 0.055 / 0.145 / 0.36 (it interpolates the noise), 1.0
0.020 / 0.065 / 0.24, 3.0 0.064 / 0.23 / 0.54 (it smooths the limits away).

On multimodal it smooths away the modes of ``sin(5 a1 / 2)``: on the default sampler's seed-0 runs
the critic's sign misclassifies 17.2 % of the box at 1.0 and 0.77 % at 0.03. Tried and not kept:
choosing the penalty per fit, among 1.0 / 0.3 / 0.1 / 0.03, by the 3-fold held-out reward error.
The fold critics then reused the chosen penalty. Default sampler, seeds 0-9, the Table 1 daemon
row, before -> after:

- multimodal: true overestimate 0.86 -> 0.22, candidates without a target 24.6 -> 13.7 %, valid
  forwarded 10 -> 49 %;
- nonconvex: true overestimate 0.73 -> 1.35 (the flanks of the tan poles, where no run is),
  truly invalid inputs certified 17 -> 155 of 200,000;
- bar2: valid forwarded 79 -> 74 %;
- disjoint4: 52 -> 59 %, certified invalid 2 -> 3;
- quadrotor: 66.8 -> 67.5 %.

The bound comes from the held-out errors against noisy observed rewards, so it did not follow the
truth: multimodal seed 0's went 1.32 -> 1.79. Each fit took 4-10x longer (12 more MLP fits)."""

QOI_MIN_R2 = 0.05
"""A QoI regression whose worst QoI explains less than this share of its runs' variance has stalled:
L-BFGS stops within a few hundred iterations at the near-constant fit (R^2 0.004-0.007). It did on
disjoint4, whose product is odd in every input, with no first-order trend for a fit from small
weights to follow: on akmcs_cover's seed-9 runs from 3 of 12 initializations, and on a 200-run
fold of seed 0 from all 12 at this penalty, and from none at a third of it (R^2 0.98). A stalled
fit is refitted from a new initialization with the penalty times ``QOI_RESTART_ALPHA``, up to
``QOI_RESTARTS`` fits in all, and the best kept; a stall costs under a second. Fits that did not
stall explained at least 0.13 (nonconvex, whose poles an MLP this smooth cannot follow), 0.44
(multimodal), 0.86 (bar2), 0.91 (disjoint4), 0.95 (bar10) and 0.99 (quadrotor), seeds 0-9."""
QOI_RESTARTS = 4
QOI_RESTART_ALPHA = 0.3


def qoi_critic(X: np.ndarray, Q: np.ndarray, envelope, seed: int, hidden=QOI_HIDDEN, alpha: float = QOI_ALPHA,
               max_iter: int = TrainConfig.critic_iters) -> CriticParams:
    """Ours, beyond the paper: a critic that estimates the QoIs, not the reward.

    The paper's critic regresses ``r = -|f_hat|`` directly (eq. 11). That target has a kink on
    the boundary, the one place the daemon's certificate (Theorem 2) needs it exact, and folds
    both sides onto one: a 300-run quadrotor critic is ~0.2 off held out, which leaves nothing
    certifiable. The QoIs themselves are smooth (the quadrotor's are the Euler rates and
    ``p = phi_dot - psi_dot sin(theta)``), so an MLP regression of them, standardized, with the
    known limits applied afterwards (``rbar = -|f_hat(q)|``), learns from the same runs what the
    reward critic cannot. L-BFGS on the full batch: deterministic for a seed, a few seconds (a
    stalled fit is restarted: `QOI_MIN_R2`). The shipped critic regresses the runs' QoIs
    saturated at the reward floor (`saturated_qois`, in `_fit_critic`).
    Runs whose QoIs are not finite are left out (they have no value to regress). ``envelope``
    holds the limits; ``alpha`` and ``max_iter`` are the L2 penalty and L-BFGS's iteration cap (by
    default a fit's, `TrainConfig.critic_iters`; `training.distill` fits the same MLP to a GP's
    noise-free posterior mean with its own).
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
    target = (Qo - mean) / scale
    best, best_r2 = None, -np.inf
    for k in range(QOI_RESTARTS):  # a restart only where the first fit stalled (see QOI_MIN_R2)
        reg = MLPRegressor(hidden_layer_sizes=tuple(hidden), activation=QOI_ACTIVATION, solver="lbfgs",
                           alpha=alpha * QOI_RESTART_ALPHA**k, max_iter=max_iter, tol=1e-7,
                           random_state=(int(seed) + k * 1_000_003) % (2**32))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)  # the iteration cap is the budget
            reg.fit(Xo, target[:, 0] if target.shape[1] == 1 else target)  # one QoI: sklearn wants a 1-d target
        pred = reg.predict(Xo).reshape(target.shape)
        r2 = float(np.min(1.0 - np.mean((pred - target) ** 2, axis=0)))  # the worst QoI's (the targets have variance 1)
        if r2 > best_r2:
            best, best_r2 = reg, r2
        if r2 >= QOI_MIN_R2:
            break
    reg = best
    layers = [(np.asarray(w, float).T.copy(), np.asarray(b, float).copy()) for w, b in zip(reg.coefs_, reg.intercepts_)]
    return CriticParams([layers], QOI_ACTIVATION, mean, scale, "qoi", envelope)


def saturated_qois(Q: np.ndarray, envelope, reach: float = -REWARD_FLOOR) -> np.ndarray:
    """``Q`` with each QoI clipped to where some limit on it is within ``reach`` margins: what the
    QoI critic regresses.

    Beyond that every limit on the QoI is ``reach`` or more away, on the same side as before, so
    the clip keeps each run's label and its floored reward (`reward_of`) exactly. It keeps the
    regression's scale from outliers the reward does not see: nonconvex's ``tan`` poles put runs at
    ``f`` of -100 or less, disjoint4's product reaches 30 margins, and their weight in the
    standardization and the squared loss flattens the fit near the boundary, where the daemon's
    certificate needs it. Only the critic: the Gaussian processes did worse on saturated QoIs, since
    the clip's kink is no stationary process (seeds 0-9). With the sampler's and the classifier's
    saturated, disjoint4 misclassified 1.3-2.5 % against 0.4-0.7 %; with the classifier's alone,
    1.52 % against 0.61 %. Offered as one more classifier source, ranked held out with the others,
    disjoint4 never chose it and nonconvex chose it on 3 seeds, for the same mean (1.27 %). Of the
    six built-in problems only nonconvex and disjoint4 have runs beyond the floor's reach. With it and `QOI_MIN_R2`'s restarts (akmcs_cover,
    seeds 0-9, Table 1's daemon row), disjoint4's critic bound went 1.60 -> 0.85 (mean), the truly
    valid candidates passed unchanged 0.51 -> 0.75 and those left without a target 10 % -> 0 %;
    nonconvex's 0.97 -> 0.86, 0.42 -> 0.55 and 20 % -> 15 %, but its certificate's targets that
    are truly invalid went 1.5 % -> 2.4 % (on the flanks of the valid tongue at the pole, and at a
    corner the SVM extrapolates as valid, where its SVM and its critic are wrong together).
    """
    Q = np.array(Q, float)
    for name, idx in qoi_groups(envelope):
        on = [envelope.limits[k] for k in idx]
        i = envelope.qois.index(name)
        Q[:, i] = np.clip(Q[:, i], min(lim.value - reach * lim.s for lim in on), max(lim.value + reach * lim.s for lim in on))
    return Q


def distilled_critic(gp, X: np.ndarray, envelope, seed: int, config: DistillConfig = DistillConfig()) -> CriticParams:
    """``qoi_distilled``: `qoi_critic`'s MLP fitted to ``gp``'s posterior-mean QoIs (unit inputs ->
    QoIs) at `training.distill.distill_data`'s inputs instead of to the runs ``X``' noisy QoIs."""
    x, q = distill_data(gp, X, envelope, seed, config)
    return qoi_critic(x, q, envelope, seed, alpha=config.alpha, max_iter=config.max_iter)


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
    cv = _cross_validate(hist, problem, seed, config, regressions=False)
    return None if cv is None else cv["reward"]


def _cross_validate(hist: History, problem: Problem, seed: int, config: TrainConfig, regressions: bool = True) -> dict | None:
    """K-fold predictions of each run by models fitted without it: the critic's ``reward``, the
    label SVM's ``svm_valid`` and, with ``regressions``, the signed ``f_hat`` of each of
    ``config.regression_svm.sources`` (``regressions``: name -> array; the critic only where it
    regresses the QoIs); ``None`` with too few runs. `fit` runs `_cv_plan`'s tasks itself, beside
    its other fits."""
    plan = _cv_plan(hist, problem, seed, config, regressions)
    if plan is None:
        return None
    tasks, cv = plan
    in_threads(tasks)
    return cv


def _cv_plan(hist: History, problem: Problem, seed: int, config: TrainConfig, regressions: bool = True):
    """`_cross_validate`'s fits as independent tasks, each fitting one model without one fold and
    writing its predictions of that fold into the arrays of the returned dict (complete once every
    task has run), or ``None`` with too few runs."""
    X, F, E, _ = hist.arrays()
    Q = np.asarray(hist.qois, float)
    n, folds = len(X), config.critic_folds
    if folds < 2 or n < 2 * folds:
        return None
    r = reward_of(F)
    valid = np.nan_to_num(F, nan=-1.0) >= 0
    p_wrong = label_flip_prob(problem.envelope, Q, E) if config.svm.weighting == "flip" else None
    perm = np.random.default_rng([seed, 11]).permutation(n)
    pred = np.empty(n)
    svm_valid = np.zeros(n, bool)
    sources = tuple(config.regression_svm.sources) if regressions else ()
    # the critic is a source only where it regresses the QoIs from the runs: a distilled critic is a
    # lossy copy of the ``gp`` source (quadrotor sac@300 seeds 100-101: it ranked first by a hair and
    # the SVM fitted to it misclassified 1.18-1.57 % where the one fitted to ``gp`` does 1.03-1.07 %)
    qoi = config.shipped_critic == "qoi"
    distilled = config.shipped_critic == "qoi_distilled"
    regs = {name: np.full(n, np.nan) for name in sources if name != "critic" or qoi}
    positive = positive_qois(Q)  # ``gp_log``'s QoIs, from all runs (each fold's runs are positive there too)
    if not positive.any():
        regs.pop("gp_log", None)  # it would be ``gp`` again
    f_hat, restarts = problem.envelope.f_hat, config.regression_svm.gp_restarts

    def fold(k: int) -> list:
        test = perm[k::folds]
        train = np.setdiff1d(perm, test)
        s, Xt, Qt, Et = seed + 1 + k, X[train], Q[train], E[train]

        def critic(gp=None):
            fitted = _fit_critic(Xt, Qt, r[train], problem, s, config, eps=Et, gp=gp)
            pred[test] = _critic_rewards(fitted, X[test])
            if "critic" in regs:
                regs["critic"][test] = f_hat(fitted.qois(X[test]))

        def gp_source():  # the fold's GP, shared by the ``gp`` source and a distilled critic
            gp = qoi_gp(Xt, Qt, Et, s, restarts)
            if "gp" in regs:
                regs["gp"][test] = f_hat(gp(X[test]))
            if distilled:
                critic(gp)

        def other_source(name):
            def task():
                regs[name][test] = f_hat(_gp_source(name, Xt, Qt, Et, s, config, positive)(X[test]))
            return task

        def margin():
            regs["gp_margin"][test] = margin_gp(Xt, Qt, Et, problem.envelope, s, restarts)(X[test])

        def svm():
            svc = fit_svm(Xt, valid[train], Et, config.eps_ref, config.svm, p_wrong=None if p_wrong is None else p_wrong[train])
            svm_valid[test] = (svc.decision_function(X[test]) >= 0) if svc is not None else bool(valid[train].all())

        tasks = [gp_source] if "gp" in regs or distilled else []
        tasks += [other_source(name) for name in regs if name in GP_SOURCES and name != "gp"]
        tasks += ([margin] if "gp_margin" in regs else []) + ([] if distilled else [critic]) + [svm]
        return tasks

    tasks = [t for k in range(folds) for t in fold(k)]
    return tasks, {"reward": pred, "regressions": regs, "svm_valid": svm_valid}


def critic_error_stats(r, rbar, cv, E, config, misclassified=None) -> dict:
    """The critic's error statistics a model file carries: ``r`` the observed rewards, ``rbar``
    the critic's in-sample estimates, ``cv`` its held-out ones (None: in-sample only), ``E`` the
    runs' tolerances, ``misclassified`` the runs the held-out classifier gets wrong (optional).

    What the daemon reads (Theorem 2's bound, eq. 17's cutoff) is the held-out error when there is
    one. It is measured against the observed, noisy rewards, so it errs on the safe side -- by
    far, for runs whose own noise dwarfs the critic's error: the adaptive samplers run far from
    the boundary at up to 5 eps_ref (quadrotor sac@300: |observed - true| 0.10 on those runs,
    against the QoI critic's held-out 0.026). So the statistics come from the runs at or below
    the reference tolerance when there are enough of them (near the boundary, where the
    certificate is decided), else from all runs. ``certification`` is the bound Theorem 2's
    certificate uses, from the held-out errors of the runs nearest the boundary
    (`training.certification`); it is left out without held-out estimates or enough runs."""
    held = rbar if cv is None else cv
    low = at_reference(E, config.eps_ref)
    use = low if low.sum() >= max(MIN_STAT_RUNS, 2 * config.critic_folds) else np.ones(len(E), bool)
    stats = error_stats(r[use], held[use], E[use])
    stats["source"] = "in_sample" if cv is None else f"{config.critic_folds}-fold"
    stats["runs_used"] = "all" if use.all() else "eps <= eps_ref"
    stats["all_runs"] = error_stats(r, held, E)
    stats["in_sample"] = error_stats(r, rbar, E)
    # held-out only; with a sign gate the bound is raised where the classifier errs, not withheld
    cert = None if cv is None else certification_bound(r, cv, E, config.eps_ref, misclassified, gated=config.sign_gate)
    if cert is not None:  # the daemon's bound for Theorem 2 (`mavguard.setpoint_filter.error_bound_of`)
        stats["certification"] = cert
    return stats


def _build_model(problem, sampler, config, seed, hist, classifier, critic, total_cost, cv, misclassified=None) -> EnvelopeModel:
    X, F, E, C = hist.arrays()
    r = reward_of(F)
    stats = critic_error_stats(r, _critic_rewards(critic, X), None if cv is None else cv["reward"], E, config, misclassified)
    before = np.asarray(hist.rbar_before, float)
    stats["before_run"] = error_stats(r, before, E)  # out-of-sample: the estimate that set eps
    cfg = json.loads(json.dumps(asdict(config)))  # as the model file will hold it (tuples are lists)
    meta = {
        "problem": problem.name,
        "problem_source": problem.extra.get("source"),  # a user's YAML problem: its file, so evaluate finds it
        "sampler": sampler.name,
        "seed": int(seed),
        "runs": int(len(X)),
        "cost": float(total_cost),
        "cost_monte_carlo": float(cost_of(E, config.eps_ref, "monte_carlo").sum()),
        "cost_iterative": float(cost_of(E, config.eps_ref, "iterative").sum()),
        "eps_ref": config.eps_ref,
        "train_config": cfg,
        "refits": [list(map(float, t)) for t in hist.refits],
        "failed_runs": [_plain_run(r) for r in hist.failed],
        "cancelled_runs": [_plain_run(r) for r in hist.cancelled],
        "replayed_runs": int(hist.replayed),
    }
    svm = classifier.params() if isinstance(classifier, (ScaledSVC, IntersectionSVC)) else svm_params(classifier, X, F >= 0)
    return EnvelopeModel(problem.box, problem.envelope, svm, critic, stats, meta)


def _plain_run(record: dict) -> dict:
    """A run's record with plain lists and floats, as the model file's JSON metadata holds it."""
    return {k: (np.asarray(v, float).tolist() if isinstance(v, np.ndarray) else
                float(v) if isinstance(v, np.floating) else v) for k, v in record.items()}
