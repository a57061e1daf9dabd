"""Algorithm 1 (paper Section IV): SAC input selection and the classifier loop, top to bottom.

    1-3   A^train, A^b <- {}; A^sampled <- GenerateSamples(A)   `run`: seeding, pool, check set
    4     while SVM not converged                                `run`: budget, class-change rule
    5     while pi not converged                                 one inner loop: ``round_size`` runs
    6-7     a^s <- ClosestValue(A^sampled, Actor(pi_phi))  (13)  `SACSampler.propose`
    8-9     eps(a^s) <- Bound(d_t Critic(a^s), eps_max, eps_min) (12)  `SACSampler.tolerance`
    10      y <- SimulationRun(a^s, eps(a^s))                    `run`: up to q in flight (`training.dispatch`)
    11      r(a^s) <- Reward(y)                            (11)  `reward_of`
    12-17   A^b, A^train, theta (9), phi (10)                    `SACSampler.observe`
    19    SVM <- TrainClassifier(A^train, eps)                   `run` (`training.svm.fit_svm`)
    20-21 A^sampled <- A^sampled \\ BoundaryNeighborhood  (14)    `SACSampler.end_round`

`run` is the loop every sampler shares (`training.sampler`); `SACSampler` is the input selection of
lines 6-17 (``sac``; ``sac_paper`` as printed, `PAPER_ALGORITHM1`), and `GreedyACSampler` the
paper's greedy selection with the same critic-set tolerance (eq. 18). The learner behind the actor
and critic (eq. 7, 9, 10) is `training.sac.StatelessSAC`; the pool (eq. 13, 14) is
`training.pool.CandidatePool`. Every run's noise comes from its own seeded stream (seed, run
index), so a run's result does not depend on the executor; with q = 1 runs in flight, nor does
the fit. With q > 1 the fit depends on the order in which runs finish.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from mavguard.sign_gate import SIGN_GATE_K, SIGN_GATE_SURE_K

from .baselines import GreedySampler
from .dispatch import Dispatcher, PendingRun
from .executors import RunPool
from .journal import Journal
from .classifier import RegressionSVMConfig
from .distill import DistillConfig
from .pool import CandidatePool
from .problem import Problem
from .sac import SACConfig, StatelessSAC
from .sampler import Sampler
from .svm import ConstantClassifier, SVMConfig, fit_svm, label_flip_prob


@dataclass(frozen=True)
class Algorithm1Config:
    """The input selection's hyper-parameters (lines 5-21), the tolerance's (eq. 12) and the SAC's."""

    inner_runs: int = 10
    """Runs per inner loop (lines 5-18) before the SVM is refit."""
    r_c: float = -0.05
    """Boundary cut-off: runs with reward >= r_c join the boundary set A^b (line 12)."""
    d_b: float = 0.05
    """Boundary-neighbourhood radius in the normalized space (eq. 14)."""
    d_t: float = 1.0 / 3.0
    """eq. 12: tolerance per unit of estimated distance to the boundary. The paper leaves it to the
    user; ours: a QoI noise ``eps * |y|`` puts a noise of about ``eps`` on a margin near its limit, so
    ``eps = d_t |rbar|`` flips a label with probability ``Phi(-1 / d_t)`` where the critic is right:
    1/3 keeps that at Phi(-3) = 0.13 % (0.5 allowed 2.3 %, and cost the quadrotor a point of
    misclassification at 300 runs)."""
    eps_min_factor: float = 0.2
    """eq. 12: eps_min = factor * eps_ref (paper Section VII.A: 0.2)."""
    eps_max_factor: float = 5.0
    """eq. 12: eps_max = factor * eps_ref (paper Section VII.A: 5); also the tolerance before the
    critic has seen a run (nothing learned yet: no reason to trust a tight one)."""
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
    sac: SACConfig = field(default_factory=SACConfig)
    """The actor's and critic's hyper-parameters (phi, theta: eq. 7, 9, 10)."""


SHIPPED_CRITICS = ("qoi", "qoi_distilled", "reward")


@dataclass(frozen=True)
class TrainConfig:
    """What a fit is asked to do: the loop's budget and stopping rule (lines 3-4, 19), the shipped critic."""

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
    """q: runs kept in flight at once (the executor's width keeps it busy), each taken in as it finishes."""
    retries: int = 2
    """Times a run that raised, timed out or lost its worker is run again, then failed (`History.failed`)."""
    run_timeout_s: float | None = None
    """On an executor, a run with no result after this long counts as failed (None: no limit)."""
    svm: SVMConfig = field(default_factory=SVMConfig)
    """The classifier of line 19."""
    sampler_convergence: bool = True
    """Also stop when the sampler's own convergence rule says so (``Sampler.converged``; only
    ``basudhar_missoum`` has one, CODES's exponential fit of its class-change rates)."""
    critic_folds: int = 3
    """K of the K-fold cross-validation that estimates the shipped critic's error (eq. 16-17,
    Theorem 2); below 2, or with fewer than 2 K runs, the in-sample error is all there is."""
    critic_steps: int = 3000
    """Gradient steps for the post-hoc critic of samplers that train none themselves."""
    critic_iters: int = 2000
    """L-BFGS iterations at most of the ``qoi`` critic's MLP, and of each of its K-fold refits
    (`training.trainer.qoi_critic`). Most fits stop before it, at L-BFGS's tolerance (the noise-free
    QoIs of 300 uniform quadrotor inputs: 211 iterations; of 16 bar2 inputs: 427, 0.25 s)."""
    shipped_critic: str = "qoi"
    """The critic the model file carries for the daemon: ``qoi`` (ours: an MLP regression of the
    QoIs, ``rbar = -|f_hat(q)|`` by the known limits; see `training.trainer.qoi_critic`) or
    ``reward`` (the paper's ``Q_theta``: the SAC sampler's own critic, or a post-hoc one for
    samplers without) or ``qoi_distilled`` (ours: the same MLP fitted to a Gaussian process's
    posterior-mean QoIs at many inputs; `training.distill`, where the measurements are). Not the
    default: on quadrotor sac@300 it halves the critic's true overestimate near the boundary, but
    the Table 1 daemon row's valid_unchanged went 0.826 -> 0.818 on seed 0 (0.767 -> 0.869 on seed 1),
    since the certification gate then withholds the near-boundary bound. With akmcs_cover it lowers
    the bound on five of the six problems (the README has the numbers), at 25-30 s a fit."""
    distill: DistillConfig = field(default_factory=DistillConfig)
    """How ``qoi_distilled`` queries its GP and fits the MLP (`training.distill`)."""

    regression_svm: RegressionSVMConfig = field(default_factory=RegressionSVMConfig)
    """How the ``regression`` classifier is fitted (`training.classifier`)."""
    sign_gate: bool = True
    """Ship a sign gate (ours, `mavguard.sign_gate`): a Gaussian process per QoI on all runs, which
    the certificate asks to be sure, by ``sign_gate_k`` posterior sd, that every limit holds."""
    sign_gate_k: float = SIGN_GATE_K
    """Posterior sd the gate's margins must clear (`mavguard.sign_gate.SIGN_GATE_K`): larger refuses
    more far from the runs."""
    sign_gate_sure_k: float | None = SIGN_GATE_SURE_K
    """Posterior sd at which the certificate no longer asks the critic's error bound
    (`mavguard.sign_gate.SIGN_GATE_SURE_K`); ``None``: it always does."""
    classifier: str = "regression"
    """The SVM the model file ships (`training.classifier`): ``regression`` (ours: fitted to the QoI
    critic's or a GP's labels where that beats the label SVM on held-out runs) or ``paper`` (the loop's
    own label SVM, line 19). The loop itself always refits the label SVM (the samplers read it)."""

    def __post_init__(self):
        if self.classifier not in ("regression", "paper"):
            raise ValueError(f"classifier {self.classifier!r} is not 'regression' or 'paper'")
        if self.shipped_critic not in SHIPPED_CRITICS:
            raise ValueError(f"shipped_critic {self.shipped_critic!r} is not one of {SHIPPED_CRITICS}")
        if not self.critic_iters >= 1:
            raise ValueError(f"critic_iters must be at least 1 L-BFGS iteration, got {self.critic_iters}")
        if not self.sign_gate_k >= 0.0:  # before the runs, not after them (NaN too)
            raise ValueError(f"sign_gate_k must be >= 0 posterior sd, got {self.sign_gate_k}")
        if self.sign_gate_sure_k is not None and not self.sign_gate_sure_k >= self.sign_gate_k:
            raise ValueError(f"sign_gate_sure_k must be None or at least sign_gate_k ({self.sign_gate_k}), "
                             f"got {self.sign_gate_sure_k}")


#: Algorithm 1 exactly as printed: one actor proposal per run, snapped to the pool (eq. 13), the
#: critic only setting the tolerance (eq. 12); boundary neighbourhoods removed (eq. 14).
PAPER_ALGORITHM1 = Algorithm1Config(proposals=1, pool_candidates=0, score="critic", two_sided=False, novelty=0.0)


#: Rewards are clipped here: a margin of 5 (five times a limit away) says "far from the boundary"
#: as well as one of 5,000 does, and a pole of tan() (nonconvex) must not swamp the normalization.
REWARD_FLOOR = -5.0


def reward_of(f_hat) -> np.ndarray:
    """eq. 11, ``r = -|f_hat|``, floored at ``REWARD_FLOOR``; a NaN QoI is as far as it gets."""
    return np.maximum(-np.abs(np.nan_to_num(np.asarray(f_hat, float), nan=np.inf)), REWARD_FLOOR)


def adaptive_tolerance(rbar: np.ndarray, eps_ref: float, config: Algorithm1Config = Algorithm1Config()) -> np.ndarray:
    """eq. 12: ``eps(a) = bound(|d_t * rbar(a)|, eps_min, eps_max)``."""
    return np.clip(np.abs(config.d_t * np.asarray(rbar, float)), config.eps_min_factor * eps_ref,
                   config.eps_max_factor * eps_ref)


class _CriticTolerance:
    """A stateless SAC whose critic estimates the reward of a candidate before it is run."""

    config = Algorithm1Config()

    def _make_sac(self, ctx):
        self.sac = StatelessSAC(ctx.dim, self.config.sac, seed=int(ctx.rng.integers(2**31)))

    def critic_estimate(self, x_unit):  # line 8
        if self.sac.n_samples_ == 0:
            return None
        return self.sac.predict_reward(x_unit)

    def tolerance(self, x_unit, ctx):  # line 9
        rbar = self.critic_estimate(x_unit)
        if rbar is None:
            return np.full(len(x_unit), self.config.eps_max_factor * ctx.eps_ref)
        return adaptive_tolerance(rbar, ctx.eps_ref, self.config)  # eq. 12 / 18

    def observe(self, x_unit, reward, eps, ctx):  # lines 16-17
        self.sac.observe(x_unit, reward)  # eq. 9, 10: gradient steps over all samples seen


class SACSampler(_CriticTolerance, Sampler):
    """Algorithm 1: the actor proposes, the proposal snaps to the pool, the critic sets the tolerance."""

    name = "sac"
    adaptive = True

    def __init__(self, config: Algorithm1Config = Algorithm1Config()):
        self.config = config
        self.round_size = config.inner_runs

    def start(self, ctx):  # lines 2 and the SAC's seeding
        super().start(ctx)
        self._make_sac(ctx)
        self.boundary = []  # A^b

    def propose(self, n, ctx):  # lines 6-7
        return self.propose_batch(n, ctx, np.empty((0, ctx.dim)))

    def propose_batch(self, n, ctx, pending):
        """``n`` inputs with the runs at ``pending`` in flight: as many actor samples (``K = 1``), or
        the K-candidate choice below with the pending inputs counted as runs in its novelty term
        and its valid/invalid alternation; each snapped to a distinct pool point."""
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
        d_min = cKDTree(np.vstack([self.sac.x_unit_, pending])).query(pts)[0]
        s = ctx.classifier.decision_function(pts) if ctx.classifier is not None and ctx.n_classes_seen == 2 else None
        closeness = -np.abs(s) if self.config.score == "svm" and s is not None else self.sac.predict_reward(pts)
        score = closeness + self.config.novelty * d_min
        if self.config.two_sided and s is not None:
            side = s >= 0
            chosen = []
            for j in range(n):
                want = (ctx.runs + len(pending) + j) % 2 == 0  # valid side on even runs, invalid on odd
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

    def observe(self, x_unit, reward, eps, ctx):  # lines 12-17
        for x, r in zip(x_unit, reward):
            if r >= self.config.r_c:  # lines 12-14
                self.boundary.append(np.array(x))
        super().observe(x_unit, reward, eps, ctx)  # lines 15-17

    def end_round(self, ctx):  # lines 20-21
        if self.boundary:
            ctx.pool.remove_near(np.stack(self.boundary), self.config.d_b)  # eq. 14


class PaperSACSampler(SACSampler):
    """Algorithm 1 literally (`PAPER_ALGORITHM1`), kept to measure what our changes buy."""

    name = "sac_paper"

    def __init__(self, config: Algorithm1Config = PAPER_ALGORITHM1):
        super().__init__(config)


class GreedyACSampler(_CriticTolerance, GreedySampler):
    """Greedy selection with the critic-adaptive tolerance (eq. 18): the paper's best performer.

    Only ``config``'s tolerance (``d_t``, ``eps_min_factor``, ``eps_max_factor``) and SAC fields apply.
    """

    name = "greedy_ac"
    adaptive = True

    def __init__(self, config: Algorithm1Config = Algorithm1Config()):
        self.config = config

    def start(self, ctx):
        super().start(ctx)
        self._make_sac(ctx)


# ------------------------------------------------------------------------------ the loop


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
    last_qois: np.ndarray | None = None
    envelope: object = None
    """The problem's limits (for samplers that regress the QoIs)."""
    budget_runs: int | None = None
    """The fit's run budget (`TrainConfig.budget_runs`), for samplers that plan a share of it."""


@dataclass
class History:
    """Every run in order (inputs, QoIs, margins, tolerances, costs, the critic's estimate before
    it) in the order they were taken in, every refit as ``(runs, cost, changed_share)``, and the runs
    that were not taken in: failed and cancelled ones."""

    x_unit: list = field(default_factory=list)
    qois: list = field(default_factory=list)
    f_hat: list = field(default_factory=list)
    eps: list = field(default_factory=list)
    cost: list = field(default_factory=list)
    rbar_before: list = field(default_factory=list)
    refits: list = field(default_factory=list)
    failed: list = field(default_factory=list)  # runs that failed every attempt (`Outcome.record`)
    cancelled: list = field(default_factory=list)  # runs in flight when the loop stopped on convergence
    replayed: int = 0  # runs taken from the journal instead of being run

    def arrays(self):
        return (np.asarray(self.x_unit), np.asarray(self.f_hat), np.asarray(self.eps), np.asarray(self.cost))


@dataclass
class LoopResult:
    """What the loop ends with: the runs, the last classifier (line 23), the run count and cost."""

    history: History
    classifier: object
    runs: int
    cost: float


def run(problem: Problem, sampler: Sampler, config: TrainConfig = TrainConfig(), seed: int = 0,
        executor: RunPool | None = None, progress=None, journal: Journal | None = None) -> LoopResult:
    """Algorithm 1's loop with ``sampler`` choosing the inputs (lines 6-17 for ``sac``).

    Up to ``config.batch`` runs are in flight on ``executor`` (inline without one), each taken in
    as it finishes (`training.dispatch.Dispatcher`; from ``journal`` first if it holds it); the
    sampler proposes as many new inputs as runs finished, with the pending ones taken into account
    (`Sampler.propose_batch`); the classifier is refit every ``sampler.round_size`` finished runs.
    Stops on the run/cost budget (a failed run counts towards it), when at most ``converge_tol`` of
    a fixed check set changes class for ``converge_patience`` refits, or on the sampler's own rule
    (``sampler_convergence``); runs then still in flight are cancelled (`History.cancelled`).
    """
    # Seeding at the top: one root for the pool, the sampler's draws and the check set; each run's
    # noise has its own stream [seed, 7, run index in submission order].
    root = np.random.SeedSequence(seed)
    pool_ss, sampler_ss, check_ss = root.spawn(3)
    ctx = Context(problem.dim, CandidatePool(problem.dim, config.pool_size, np.random.default_rng(pool_ss)),
                  np.random.default_rng(sampler_ss), config.eps_ref, envelope=problem.envelope,
                  budget_runs=config.budget_runs)  # line 3
    check = np.random.default_rng(check_ss).uniform(-1, 1, size=(config.check_size, problem.dim))
    hist = History()  # line 1: A^train
    sampler.start(ctx)  # line 2
    runs = Dispatcher(problem, executor, config.retries, config.run_timeout_s, journal, config.budget_runs)
    q = max(1, config.batch)
    total_cost, last_labels, calm, submitted = 0.0, None, 0, 0

    def budget_left() -> int:
        left = config.budget_runs - submitted
        if config.budget_cost is not None and total_cost >= config.budget_cost:
            return 0
        return left

    while True:  # line 4
        finished = 0
        while finished < max(1, sampler.round_size):  # lines 5-18
            k = min(q - runs.in_flight, budget_left())
            if k > 0:
                x = sampler.propose_batch(k, ctx, runs.pending_x_unit(problem.dim))  # lines 6-7
                eps = sampler.tolerance(x, ctx)  # lines 8-9
                rbar = sampler.critic_estimate(x)
                a = problem.box.from_unit(x)
                for j in range(k):  # line 10, on the executor
                    i = submitted + j
                    runs.submit(PendingRun(i, x[j], a[j:j + 1], float(eps[j]), np.nan if rbar is None else rbar[j], [seed, 7, i]))
                submitted += k
            if runs.in_flight == 0:
                break
            out = runs.next_done()  # the next run to finish
            finished += 1
            if out.failed:  # recorded, not training data
                hist.failed.append(out.record()); continue
            r = out.run
            f_hat = problem.envelope.f_hat(out.qois[None, :])
            reward = reward_of(f_hat)  # line 11, eq. 11
            hist.x_unit.append(r.x_unit); hist.qois.append(out.qois); hist.f_hat.append(f_hat[0])  # line 15
            hist.eps.append(np.float64(r.eps)); hist.cost.append(np.float64(out.cost)); hist.rbar_before.append(r.rbar_before)
            ctx.runs, total_cost = ctx.runs + 1, total_cost + out.cost
            ctx.last_f_hat = f_hat  # signed margin of the run just taken in, for samplers that regress them
            ctx.last_qois = np.asarray(out.qois, float)[None, :]  # its QoIs, likewise
            sampler.observe(r.x_unit[None, :], reward, np.array([r.eps]), ctx)  # lines 12-17
        if finished == 0:
            break
        if not hist.x_unit:  # every run so far failed: nothing to classify yet
            continue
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
        if (config.converge_tol > 0 and calm >= config.converge_patience) or (config.sampler_convergence and sampler.converged):
            hist.cancelled = [{"index": r.index, "x_unit": r.x_unit, "eps": r.eps} for r in runs.cancel_all()]
            break
    hist.replayed = runs.replayed
    return LoopResult(hist, ctx.classifier, ctx.runs, total_cost)  # line 23
