"""The anchors of anchors.md: the methods mavguard's samplers are measured against.

All three sit behind the one `Sampler` interface, draw from the shared candidate pool and run at the
fixed tolerance ``eps_ref`` (the base ``tolerance``):

    basudhar_missoum  paper [7]: SVM boundary samples, two max-min samples then one anti-locking
                      sample, SVM refit after every sample (CODES ``edsd.m``, ``mm.m``, ``anti_lock.m``)
    gp_straddle       Bryan et al. 2005: a GP regression of the observed margin ``f_hat``; query
                      ``argmax 1.96 sigma(x) - |mu(x)|`` (level set ``f_hat = 0``)
    skactiveml_us     scikit-activeml's ``UncertaintySampling`` (margin sampling) around a
                      sigmoid-calibrated RBF ``SVC``: what a user would pick off the shelf

and `gp_random_reference`, anchors.md's outside reference (a GP of each QoI on a random design,
classified by the limits), which is a number to beat rather than a sampler.

One classifier is measured: the trainer fits the shared SVM (``TrainConfig.svm``) on every run,
whatever the sampler. The anchors' own models (Basudhar-Missoum's CODES-style SVM, the GP,
scikit-activeml's calibrated SVC) only choose the samples, so the comparison is of sampling rules
under one classifier.

The interface hands ``observe`` the reward ``-|f_hat|`` only; the sign (the label, and the margin
the GP regresses) comes from ``ctx.last_f_hat``, the signed margins of the batch just run, which
the loop (`training.algorithm1.run`) sets before calling ``observe``. A run is labelled as the
trainer labels it: valid iff ``f_hat >= 0``, a NaN margin invalid.
"""

from __future__ import annotations

import importlib.util
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel
from sklearn.svm import SVC

from mavguard.errors import MavguardError

from .sampler import Sampler, far_from, pending_radius
from .svm import SVMConfig

#: Whether the optional scikit-activeml package (the ``skactiveml_us`` anchor) is installed; decided
#: once, here. `training.samplers` registers a factory that says what to install when it is not.
SKACTIVEML_AVAILABLE = importlib.util.find_spec("skactiveml") is not None


class AnchorError(MavguardError, RuntimeError):
    """An anchor sampler cannot go on; ``sampler`` names it, ``problem`` says what to change."""

    def __init__(self, sampler: str, problem: str):
        self.sampler = sampler
        self.problem = problem
        super().__init__(f"sampler {sampler}: {problem}")


class _AnchorSampler(Sampler):
    """Keeps every labelled run (inputs and signed margins) and a random initial design."""

    round_size = 1
    initial_design = 10

    def start(self, ctx) -> None:
        super().start(ctx)
        self.X_ = np.empty((0, ctx.dim))
        self.f_ = np.empty(0)

    @property
    def y_(self) -> np.ndarray:
        """Labels +1 (valid) / -1 (invalid) of the runs so far, as the trainer labels them."""
        return np.where(np.nan_to_num(self.f_, nan=-1.0) >= 0, 1, -1)

    def observe(self, x_unit, reward, eps, ctx) -> None:
        f = getattr(ctx, "last_f_hat", None)
        if f is None or len(f) != len(x_unit):
            raise AnchorError(self.name, "needs the signed margins of the runs in ctx.last_f_hat "
                                         "(set by training.algorithm1.run before observe)")
        self.X_ = np.vstack([self.X_, np.asarray(x_unit, float)])
        self.f_ = np.concatenate([self.f_, np.asarray(f, float)])

    def in_initial_design(self) -> bool:
        """True while the sampler still draws its initial design: too few runs, or one class only."""
        return len(self.f_) < self.initial_design or len(np.unique(self.y_)) < 2

    def _subset(self, ctx, m: int) -> np.ndarray:
        """A random subset of at most ``m`` alive pool indices."""
        alive = ctx.pool.alive_indices()
        return alive if len(alive) <= m else ctx.rng.choice(alive, size=m, replace=False)


# ------------------------------------------------------------------------- Basudhar-Missoum [7]


@dataclass(frozen=True)
class BMConfig:
    """Basudhar-Missoum's knobs; the defaults are CODES's where it has one."""

    C: float = 1e4
    """The sampler's own SVM penalty (CODES: 1e4, almost hard margin)."""
    n_subset: int = 10_000
    """Alive pool points scored per sample (CODES: 10^4 uniform points)."""
    n_boundary: int = 30
    """Boundary candidates: the points of least |s| among them (CODES: its 30 SQP starts)."""
    schedule: tuple[str, ...] = ("mm", "mm", "al")
    """Max-min (mm) and anti-locking (al) samples, repeating (CODES: two max-min, one anti-locking)."""
    initial_design: int = 10
    """Uniform runs before the first boundary sample (continued until both classes are seen)."""
    n_check: int = 10_000
    """Fixed uniform points on which the convergence rate r_k is measured (CODES: 10^4)."""


def to_codes_space(x_unit: np.ndarray) -> np.ndarray:
    """Our ``[-1, 1]^dim`` to CODES's ``[0, 1]^dim``: ``(x + 1) / 2`` (every distance halves).

    Nothing in the method depends on that scale: sigma is a mean distance in the same space (so
    the kernel matrix is the same), max-min is an argmax of distances and the anti-locking radius is
    a distance difference. Working in [0, 1] keeps sigma and R comparable with CODES's.
    """
    return (np.asarray(x_unit, float) + 1.0) / 2.0


def codes_svm(x01: np.ndarray, y: np.ndarray, C: float = 1e4) -> SVC:
    """CODES ``+fit/svm.m`` defaults: Gaussian kernel, ``sigma`` = mean distance between the +1 and
    the -1 samples, ``gamma = 1 / (2 sigma^2)``, penalty ``C``; unweighted (fixed tolerance)."""
    sigma = float(cdist(x01[y > 0], x01[y < 0]).mean())
    return SVC(kernel="rbf", C=C, gamma=1.0 / (2.0 * sigma**2)).fit(x01, y)


def max_min_pick(candidates: np.ndarray, samples: np.ndarray) -> int:
    """Max-min sample: the candidate farthest from its nearest sample, ``argmax_x min_i ||x - x_i||``
    (CODES smooths the min as ``(sum d_i^-40)^(-1/40)`` for SQP; on a finite set the exact min)."""
    d, _ = cKDTree(samples).query(candidates)
    return int(np.argmax(d))


def anti_lock_centre(candidates: np.ndarray, x_plus: np.ndarray, x_minus: np.ndarray):
    """The anti-locking centre among boundary candidates: ``x_c = argmax (d_minus - d_plus)^2``.

    Returns ``(k, R, c)``: the candidate's index, the radius ``R = |d_plus - d_minus| / 4`` and the
    side ``c = +1`` if ``d_plus < d_minus`` (the -1 side is under-represented there) else -1.
    """
    d_plus, _ = cKDTree(x_plus).query(candidates)
    d_minus, _ = cKDTree(x_minus).query(candidates)
    k = int(np.argmax((d_minus - d_plus) ** 2))
    return k, abs(d_plus[k] - d_minus[k]) / 4.0, (1 if d_plus[k] < d_minus[k] else -1)


def anti_lock_pick(points: np.ndarray, s: np.ndarray, x_c: np.ndarray, R: float, c: int) -> int:
    """Anti-locking sample: ``argmin c * s(x)`` over the points within ``||x - x_c|| <= R`` (it lands
    on the under-represented side); the point nearest ``x_c`` when the ball holds none."""
    d = np.linalg.norm(points - x_c, axis=1)
    ball = np.flatnonzero(d <= R)
    if ball.size == 0:
        return int(np.argmin(d))
    return int(ball[np.argmin(c * s[ball])])


def fit_exponential(k: np.ndarray, r: np.ndarray) -> tuple[float, float]:
    """Least-squares ``r_k ~ A exp(B k)`` with ``A >= 0``, ``B <= 0`` (zeros in ``r`` allowed)."""
    k, r = np.asarray(k, float), np.asarray(r, float)
    pos = r > 0
    if pos.sum() >= 2:  # start from the log-linear fit of the positive rates
        B0, logA0 = np.polyfit(k[pos], np.log(r[pos]), 1)
        A0, B0 = float(np.exp(logA0)), float(min(B0, -1e-6))
    else:
        A0, B0 = float(r.mean()) + 1e-12, -1e-6
    sol = least_squares(lambda p: p[0] * np.exp(p[1] * k) - r, x0=[A0, B0], bounds=([0.0, -np.inf], [np.inf, 0.0]))
    return float(sol.x[0]), float(sol.x[1])


def bm_converged(r_history, value_tol: float = 4e-3, slope_tol: float = -5e-4) -> bool:
    """CODES's stopping rule on the class-change rates ``r_1..r_K`` of consecutive SVMs.

    From the third rate on, fit ``r_k ~ A exp(B k)`` (``B <= 0``) and stop when, at ``k = K``, the
    fitted rate ``A exp(B k) < value_tol`` and its slope ``A B exp(B k) > slope_tol``.
    """
    r = np.asarray(r_history, float)
    if r.size < 3:
        return False
    k = np.arange(1, r.size + 1)
    A, B = fit_exponential(k, r)
    fitted = A * np.exp(B * k[-1])
    return bool(fitted < value_tol and B * fitted > slope_tol)


class BasudharMissoumSampler(_AnchorSampler):
    """Paper [7], explicit design space decomposition, pool version (anchors.md).

    After a uniform initial design, its own CODES-style SVM (`codes_svm`, in [0, 1]) is refit after
    every run (``round_size = 1``); the boundary candidates are the ``n_boundary`` pool points of
    least ``|s|`` among ``n_subset`` random alive ones; the schedule is max-min, max-min,
    anti-locking. ``r_history_`` holds CODES's convergence rates (share of ``n_check`` fixed points
    whose class changed between consecutive own SVMs); ``converged`` applies `bm_converged`.
    """

    name = "basudhar_missoum"

    def __init__(self, config: BMConfig = BMConfig()):
        self.config = config

    def start(self, ctx) -> None:
        super().start(ctx)
        self.initial_design = self.config.initial_design
        self.check01_ = to_codes_space(ctx.rng.uniform(-1, 1, size=(self.config.n_check, ctx.dim)))
        self.svm_ = None
        self.r_history_ = []
        self.kinds_ = []  # what each proposal was: "init", "mm" or "al"
        self._step = 0
        self._check_labels = None

    @property
    def converged(self) -> bool:
        """CODES's rule (`bm_converged`) on the rates of the adaptive samples (none before the
        first full max-min / anti-locking cycle: the initial design's SVMs say nothing about it)."""
        return self._step >= len(self.config.schedule) and bm_converged(self.r_history_)

    def observe(self, x_unit, reward, eps, ctx) -> None:
        super().observe(x_unit, reward, eps, ctx)
        if len(np.unique(self.y_)) < 2:
            return
        self.svm_ = codes_svm(to_codes_space(self.X_), self.y_, self.config.C)  # refit after every sample
        labels = self.svm_.decision_function(self.check01_) >= 0
        if self._check_labels is not None and self._step > 0:  # rates of the adaptive stage only
            self.r_history_.append(float(np.mean(labels != self._check_labels)))
        self._check_labels = labels

    def propose(self, n: int, ctx) -> np.ndarray:
        return self.propose_batch(n, ctx, np.empty((0, ctx.dim)))

    def propose_batch(self, n: int, ctx, pending: np.ndarray) -> np.ndarray:
        """The schedule's next ``n`` samples; the runs in flight at ``pending`` and the batch's earlier
        picks count as samples in the max-min distance (they have no labels yet)."""
        if self.svm_ is None or self.in_initial_design():
            self.kinds_ += ["init"] * n
            return super().propose(n, ctx)
        out, pending = [], [to_codes_space(p) for p in np.asarray(pending, float).reshape(-1, ctx.dim)]
        for _ in range(n):
            ctx.pool.ensure(1)
            kind = self.config.schedule[self._step % len(self.config.schedule)]
            idx = self._pick(kind, ctx, np.array(pending).reshape(-1, ctx.dim))
            x = ctx.pool.take([idx])[0]
            out.append(x); pending.append(to_codes_space(x))
            self.kinds_.append(kind)
            self._step += 1
        return np.asarray(out)

    def _pick(self, kind: str, ctx, pending01: np.ndarray) -> int:
        sub = self._subset(ctx, self.config.n_subset)
        s = self.svm_.decision_function(to_codes_space(ctx.pool.points[sub]))
        cand = sub[np.argsort(np.abs(s), kind="stable")[: self.config.n_boundary]]
        cand01 = to_codes_space(ctx.pool.points[cand])
        X01, y = to_codes_space(self.X_), self.y_
        if kind == "mm":
            return int(cand[max_min_pick(cand01, np.vstack([X01, pending01]))])
        k, R, c = anti_lock_centre(cand01, X01[y > 0], X01[y < 0])
        alive = ctx.pool.alive_indices()
        alive01 = to_codes_space(ctx.pool.points[alive])
        near = np.flatnonzero(np.linalg.norm(alive01 - cand01[k], axis=1) <= R)
        if near.size == 0:  # cannot happen while x_c is itself a pool point; kept for clarity
            return int(cand[k])
        s_near = self.svm_.decision_function(alive01[near])
        return int(alive[near[anti_lock_pick(alive01[near], s_near, cand01[k], R, c)]])


# ---------------------------------------------------------------- GP straddle (Bryan et al. 2005)


@dataclass(frozen=True)
class StraddleConfig:
    """Knobs of the GP straddle rule."""

    beta: float = 1.96
    """Straddle score ``beta * sigma(x) - |mu(x)|`` (Bryan et al.: 1.96, a 95 % interval)."""
    n_candidates: int = 4000
    """Alive pool points scored per proposal (a random subset, for speed)."""
    refit_every: int = 10
    """Re-optimize the kernel's hyper-parameters every this many runs; keep them in between."""
    n_restarts: int = 1
    """Random restarts of each hyper-parameter fit, beside the warm start from the last fit."""
    initial_design: int = 10
    """Uniform runs before the first straddle query."""
    margin_clip: float = 2.0
    """Observed margins are clipped to +-this (a NaN to -this): only the level set matters, and
    far-off values (a tan pole) would wreck a stationary GP."""


def straddle_scores(mu: np.ndarray, sigma: np.ndarray, beta: float = 1.96) -> np.ndarray:
    """Bryan et al. 2005: ``beta * sigma - |mu - t|`` at threshold ``t = 0``."""
    return beta * np.asarray(sigma) - np.abs(np.asarray(mu))


class GPStraddleSampler(_AnchorSampler):
    """Gaussian-process level-set sampling of ``f_hat = 0`` (straddle rule).

    A ``GaussianProcessRegressor`` (constant * ARD RBF + white noise, ``normalize_y``) regresses the
    observed signed margins; each proposal is the alive pool point (of a random subset) of greatest
    straddle score; a batch (or a proposal with runs in flight) is chosen by the kriging believer
    (`propose_batch`). ``gp_`` is the last fitted GP.
    """

    name = "gp_straddle"

    def __init__(self, config: StraddleConfig = StraddleConfig()):
        self.config = config

    def start(self, ctx) -> None:
        super().start(ctx)
        self.initial_design = self.config.initial_design
        self.gp_ = None
        self._seed = int(ctx.rng.integers(2**31))
        self._n_at_hyperfit = 0

    def in_initial_design(self) -> bool:  # a regression needs no second class
        return len(self.f_) < self.initial_design

    def _fit_gp(self) -> GaussianProcessRegressor:
        c = self.config.margin_clip
        target = np.clip(np.nan_to_num(self.f_, nan=-c), -c, c)
        n, dim = self.X_.shape
        if self.gp_ is None or n - self._n_at_hyperfit >= self.config.refit_every:
            if self.gp_ is None:
                kernel = (ConstantKernel(1.0, (1e-3, 1e3)) * RBF(np.ones(dim), (1e-2, 1e2))
                          + WhiteKernel(1e-2, (1e-8, 1.0)))
            else:  # warm start: the optimizer begins at the last hyper-parameters (same bounds)
                kernel = self.gp_.kernel_
            gp = GaussianProcessRegressor(kernel, normalize_y=True, n_restarts_optimizer=self.config.n_restarts,
                                          random_state=self._seed + n)
            self._n_at_hyperfit = n
        else:  # keep the last hyper-parameters: one Cholesky factorization
            gp = GaussianProcessRegressor(self.gp_.kernel_, normalize_y=True, optimizer=None)
        with warnings.catch_warnings():
            # a length scale at its upper bound is the expected answer for an input that does not
            # matter (the quadrotor's yaw angle), not a failed fit
            warnings.simplefilter("ignore", ConvergenceWarning)
            return gp.fit(self.X_, target)

    def propose(self, n: int, ctx) -> np.ndarray:
        ctx.pool.ensure(n)
        if self.in_initial_design():
            return super().propose(n, ctx)
        self.gp_ = self._fit_gp()
        sub = self._subset(ctx, self.config.n_candidates)
        mu, sd = self.gp_.predict(ctx.pool.points[sub], return_std=True)
        order = np.argsort(-straddle_scores(mu, sd, self.config.beta), kind="stable")
        return ctx.pool.take(sub[order[:n]])

    def propose_batch(self, n: int, ctx, pending: np.ndarray) -> np.ndarray:
        """Kriging believer: each pending input, then each pick, joins the GP's data with the GP's
        own mean as its value (same hyper-parameters), so its ``sigma`` shrinks there and the next
        pick goes elsewhere. With nothing pending and one pick, `propose`."""
        pending = np.asarray(pending, float).reshape(-1, ctx.dim)
        if (n == 1 and len(pending) == 0) or self.in_initial_design():
            return self.propose(n, ctx)
        ctx.pool.ensure(n)
        self.gp_ = self._fit_gp()
        sub = self._subset(ctx, self.config.n_candidates)
        c = self.config.margin_clip
        X = self.X_
        y = np.clip(np.nan_to_num(self.f_, nan=-c), -c, c)
        gp, chosen = self.gp_, []
        if len(pending):
            X, y = np.vstack([X, pending]), np.concatenate([y, gp.predict(pending)])
            gp = self._believer(X, y)
        for _ in range(min(n, len(sub))):
            mu, sd = gp.predict(ctx.pool.points[sub], return_std=True)
            score = straddle_scores(mu, sd, self.config.beta)
            score[np.isin(sub, chosen)] = -np.inf
            best = int(np.argmax(score))
            chosen.append(sub[best])
            X, y = np.vstack([X, ctx.pool.points[sub[best]]]), np.append(y, mu[best])
            gp = self._believer(X, y)
        return ctx.pool.take(np.asarray(chosen, int))

    def _believer(self, X: np.ndarray, y: np.ndarray) -> GaussianProcessRegressor:
        return GaussianProcessRegressor(self.gp_.kernel_, normalize_y=True, optimizer=None).fit(X, y)


# ---------------------------------------------------------- scikit-activeml uncertainty sampling


@dataclass(frozen=True)
class USConfig:
    """Knobs of the scikit-activeml uncertainty-sampling anchor."""

    method: str = "margin_sampling"
    """scikit-activeml's uncertainty measure (binary: margin = least confident = entropy order)."""
    n_candidates: int = 4000
    """Alive pool points offered as candidates per query (a random subset)."""
    initial_design: int = 10
    """Uniform runs before the first query (continued until each class has two runs)."""
    cv_folds: int = 5
    """Folds of the sigmoid calibration (fewer while a class has fewer runs)."""
    C: float = SVMConfig().C
    """The SVC's penalty: the shared classifier's default."""
    gamma: float | str = SVMConfig().gamma
    """The SVC's RBF width: the shared classifier's default."""


class SkactivemlUncertaintySampler(_AnchorSampler):
    """scikit-activeml's ``UncertaintySampling`` around ``SklearnClassifier(CalibratedClassifierCV(SVC))``.

    ``SVC(probability=True)`` is deprecated in scikit-learn 1.9; its replacement is a sigmoid-calibrated
    ``CalibratedClassifierCV(SVC(), ensemble=False)``, the SVC being the shared classifier's default.
    The calibration's folds need two runs of each class, so the uniform initial design lasts until
    then. The query strategy ranks a random subset of the alive pool; the chosen points leave the pool.
    """

    name = "skactiveml_us"

    def __init__(self, config: USConfig = USConfig()):
        self.config = config

    def start(self, ctx) -> None:
        super().start(ctx)
        self.initial_design = self.config.initial_design

    def in_initial_design(self) -> bool:
        counts = np.array([np.sum(self.y_ == -1), np.sum(self.y_ == 1)])
        return len(self.f_) < self.initial_design or counts.min() < 2

    def _classifier(self, seed: int):
        from sklearn.calibration import CalibratedClassifierCV
        from sklearn.model_selection import StratifiedKFold
        from skactiveml.classifier import SklearnClassifier

        folds = int(min(self.config.cv_folds, np.sum(self.y_ == -1), np.sum(self.y_ == 1)))
        svc = SVC(kernel="rbf", C=self.config.C, gamma=self.config.gamma)
        cal = CalibratedClassifierCV(svc, method="sigmoid", ensemble=False,
                                     cv=StratifiedKFold(folds, shuffle=True, random_state=seed))
        return SklearnClassifier(cal, classes=[-1, 1], random_state=seed)

    def propose(self, n: int, ctx) -> np.ndarray:
        return self.propose_batch(n, ctx, None)

    def propose_batch(self, n: int, ctx, pending) -> np.ndarray:
        """scikit-activeml's batch of the ``n`` most uncertain candidates, none of them within
        `pending_radius` of a run in flight at ``pending``."""
        from skactiveml.pool import UncertaintySampling

        ctx.pool.ensure(n)
        if self.in_initial_design():
            return super().propose(n, ctx)
        seed = int(ctx.rng.integers(2**31))
        clf = self._classifier(seed).fit(self.X_, self.y_.astype(float))
        if not clf.is_fitted_:  # skactiveml then predicts class frequencies: uncertainty sampling would be random
            raise AnchorError(self.name, "scikit-activeml could not fit the calibrated SVC (see its warning)")
        sub = self._subset(ctx, self.config.n_candidates)
        if pending is not None and len(pending):  # runs in flight: no candidate next to one of them
            keep = far_from(ctx.pool.points[sub], pending, pending_radius(len(self.f_) + len(pending) + n, ctx.dim))
            sub = sub[keep] if keep.sum() >= n else sub
        qs = UncertaintySampling(method=self.config.method, random_state=seed)
        chosen = qs.query(self.X_, self.y_.astype(float), clf, fit_clf=False, candidates=ctx.pool.points[sub],
                          batch_size=min(n, len(sub)))
        return ctx.pool.take(sub[np.asarray(chosen, int)])



# ---------------------------------------------------------- reference: GP regression on a random design


def gp_random_reference(problem, runs: int, seed: int, eps_ref: float = 0.05, n_restarts: int = 1) -> dict:
    """anchors.md's outside reference: ``runs`` uniform random inputs at ``eps_ref``, a Gaussian
    process per QoI (constant * ARD RBF + white noise, QoIs standardized), classified by the known
    limits (``f_hat`` of the posterior mean >= 0). Not a sampler and not a model the daemon can load:
    the bar every sampler's shipped SVM is measured against. Returns its misclassification on the
    problem's test set, runs and cost (``runs``: every run at ``eps_ref`` costs 1)."""
    rng = np.random.default_rng([seed, 17])
    x = rng.uniform(-1.0, 1.0, size=(runs, problem.dim))
    q = np.asarray(problem.run(problem.box.from_unit(x), np.full(runs, eps_ref), rng).qois, float)
    ok = np.all(np.isfinite(q), axis=1)
    x, q = x[ok], q[ok]
    mean, sd = q.mean(axis=0), np.where(q.std(axis=0) > 1e-12, q.std(axis=0), 1.0)
    xt = problem.box.to_unit(problem.test_set)
    pred = np.empty((len(xt), q.shape[1]))
    for j in range(q.shape[1]):
        kernel = (ConstantKernel(1.0, (1e-3, 1e3)) * RBF(np.ones(problem.dim), (1e-2, 1e2))
                  + WhiteKernel(1e-2, (1e-8, 1.0)))
        gp = GaussianProcessRegressor(kernel, n_restarts_optimizer=n_restarts, random_state=seed + j)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            gp.fit(x, (q[:, j] - mean[j]) / sd[j])
        pred[:, j] = gp.predict(xt) * sd[j] + mean[j]
    valid = np.nan_to_num(problem.envelope.f_hat(pred), nan=-1.0) >= 0
    return {"misclassification": float(np.mean(valid != problem.test_labels)), "runs": int(runs), "cost": float(runs)}
