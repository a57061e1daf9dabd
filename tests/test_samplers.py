"""Each sampler's defining rule (training/baselines.py, training/algorithm1.py): greedy's two-sided least-|s| pick, the SAC
sampler's snapping (eq. 13) and boundary neighbourhoods (eq. 14), the adaptive tolerance (eq. 12),
on hand-made pools and stub classifiers; then the same rules seen through full fits on bar2."""

from __future__ import annotations

import numpy as np
import pytest

from mavguard.errors import ConfigError
from training.algorithm1 import (
    Algorithm1Config,
    Context,
    GreedyACSampler,
    SACSampler,
    TrainConfig,
    adaptive_tolerance,
    run,
)
from training.baselines import GreedySampler, RandomSampler
from training.pool import CandidatePool
from training.problems import get_problem
from training.samplers import SAMPLERS as REGISTRY
from training.samplers import make_sampler, missing_dependency

EPS_REF = 0.05


class ScriptedRng:
    """The pool's Generator: its uniform draws are the given point sets (pool, then refills)."""

    def __init__(self, *batches):
        self.batches = [np.asarray(b, float) for b in batches]

    def uniform(self, low, high, size):
        pts = self.batches.pop(0)
        assert pts.shape == tuple(size)
        return pts.copy()


def pool_of(*batches) -> CandidatePool:
    first = np.asarray(batches[0], float)
    return CandidatePool(first.shape[1], len(first), ScriptedRng(*batches))


class StubSVC:
    """Stands in for a fitted ``sklearn.svm.SVC``: ``decision_function`` is the given function."""

    def __init__(self, fn):
        self.fn = fn
        self.calls = 0

    def decision_function(self, x):
        self.calls += 1
        return self.fn(np.atleast_2d(np.asarray(x, float)))


def context(pool, classifier=None, runs=20, n_classes_seen=2, seed=0) -> Context:
    return Context(pool.dim, pool, np.random.default_rng(seed), EPS_REF, classifier=classifier,
                   runs=runs, n_classes_seen=n_classes_seen)


def rows(a) -> list:
    return [tuple(p) for p in np.asarray(a)]


# --- greedy (paper [5]) ------------------------------------------------------------------------

# s(x) = x0: believed valid where x0 >= 0. Least |s| on the valid side is P[1] (0.05), on the
# invalid side P[3] (-0.03) although P[3] is the point farthest from the origin.
P = np.array([
    [0.50, 0.00],   # s = 0.50  (+, 3rd)
    [0.05, 0.30],   # s = 0.05  (+, 1st)
    [0.20, -0.40],  # s = 0.20  (+, 2nd)
    [-0.03, 0.90],  # s = -0.03 (-, 1st)
    [-0.60, 0.10],  # s = -0.60 (-, 3rd)
    [-0.20, -0.20], # s = -0.20 (-, 2nd)
])


def test_greedy_picks_the_least_abs_s_point_on_each_side():
    svc = StubSVC(lambda x: x[:, 0])
    ctx = context(pool_of(P), svc)
    sampler = GreedySampler()
    sampler.start(ctx)
    got = sampler.propose(2, ctx)
    assert rows(got) == rows(P[[1, 3]])  # x+ first, then x-
    assert svc.calls >= 1
    assert len(ctx.pool) == 4 and not set(rows(got)) & set(rows(ctx.pool.alive_points()))


def test_greedy_rounds_walk_outwards_and_refill_when_dry():
    fresh = np.array([[0.7, 0.7], [-0.01, 0.0], [0.02, 0.5], [-0.8, 0.8], [0.9, 0.1], [-0.4, 0.4]])
    ctx = context(pool_of(P, fresh), StubSVC(lambda x: x[:, 0]))
    sampler = GreedySampler()
    sampler.start(ctx)
    assert rows(sampler.propose(2, ctx)) == rows(P[[1, 3]])
    assert rows(sampler.propose(2, ctx)) == rows(P[[2, 5]])
    assert rows(sampler.propose(2, ctx)) == rows(P[[0, 4]])
    assert len(ctx.pool) == 0 and ctx.pool.refills == 0
    assert rows(sampler.propose(2, ctx)) == rows(fresh[[2, 1]])  # the refilled pool's best pair
    assert ctx.pool.refills == 1


def test_greedy_batch_alternates_sides():
    ctx = context(pool_of(P), StubSVC(lambda x: x[:, 0]))
    sampler = GreedySampler()
    sampler.start(ctx)
    assert rows(sampler.propose(4, ctx)) == rows(P[[1, 3, 2, 5]])


def test_greedy_falls_back_to_the_other_side_when_one_is_empty():
    ctx = context(pool_of(P), StubSVC(lambda x: np.abs(x[:, 0])))  # all believed valid
    sampler = GreedySampler()
    sampler.start(ctx)
    assert rows(sampler.propose(3, ctx)) == rows(P[[3, 1, 2]])  # |s| = 0.03, 0.05, 0.20


def test_greedy_counts_s_equal_zero_as_believed_valid():
    pts = np.array([[0.0, 0.4], [-0.1, 0.0], [0.3, 0.0], [-0.5, 0.0]])
    ctx = context(pool_of(pts), StubSVC(lambda x: x[:, 0]))
    sampler = GreedySampler()
    sampler.start(ctx)
    assert rows(sampler.propose(2, ctx)) == rows(pts[[0, 1]])


def test_greedy_uses_the_pool_at_random_before_it_has_two_classes():
    svc = StubSVC(lambda x: x[:, 0])
    ctx = context(pool_of(P), svc, runs=0, n_classes_seen=1)
    sampler = GreedySampler()
    sampler.start(ctx)
    got = sampler.propose(3, ctx)
    assert svc.calls == 0  # the classifier is not consulted for the initial design
    assert set(rows(got)) <= set(rows(P)) and len(set(rows(got))) == 3 and len(ctx.pool) == 3


def test_random_proposes_distinct_pool_points_and_removes_them():
    pool = CandidatePool(2, 100, np.random.default_rng(0))
    pts = set(rows(pool.points))
    ctx = context(pool)
    sampler = RandomSampler()
    sampler.start(ctx)
    got = np.concatenate([sampler.propose(10, ctx) for _ in range(5)])
    assert len(set(rows(got))) == 50 and set(rows(got)) <= pts and len(pool) == 50


# --- sac: eq. 13 and eq. 14 --------------------------------------------------------------------


class StubActor:
    """Stands in for the SAC actor: ``sample`` returns the scripted proposals."""

    n_samples_ = 0  # nothing learned yet: Algorithm 1 as printed, one proposal per run

    def __init__(self, proposals):
        self.proposals = np.asarray(proposals, float)

    def sample(self, n):
        assert n == len(self.proposals)
        return self.proposals.copy()


def test_sac_snaps_actor_proposals_to_the_nearest_remaining_pool_points():
    rng = np.random.default_rng(1)
    pool = CandidatePool(2, 200, rng)
    pts = pool.points.copy()
    ctx = context(pool)
    sampler = SACSampler()
    sampler.start(ctx)
    proposals = np.array([[0.0, 0.0], [0.0, 0.0], [0.7, -0.2]])
    sampler.sac = StubActor(proposals)
    got = sampler.propose(3, ctx)
    d0 = np.argsort(np.linalg.norm(pts - proposals[0], axis=1))
    assert rows(got[:2]) == rows(pts[d0[:2]])  # the same proposal twice: nearest, then next nearest
    np.testing.assert_array_equal(got[2], pts[np.argmin(np.linalg.norm(pts - proposals[2], axis=1))])
    assert len(pool) == 197


def test_sac_boundary_runs_remove_their_pool_neighbourhood_and_nothing_else():
    cfg = Algorithm1Config(r_c=-0.05, d_b=0.1)
    centres = np.array([[0.2, 0.3], [-0.5, -0.5], [0.6, -0.6]])
    rewards = np.array([-0.01, -0.05, -0.2])  # the first two join A^b (r >= r_c), the third does not
    angles = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    near = np.concatenate([c + 0.095 * ring for c in centres])
    far = np.concatenate([c + 0.105 * ring for c in centres])
    pts = np.vstack([np.random.default_rng(2).uniform(-1, 1, size=(500, 2)), near, far])
    ctx = context(pool_of(pts))
    sampler = SACSampler(cfg)
    sampler.start(ctx)
    sampler.observe(centres, rewards, np.full(3, EPS_REF), ctx)
    assert rows(sampler.boundary) == rows(centres[:2])
    assert len(ctx.pool) == len(pts)  # removal happens at the end of the inner loop
    sampler.end_round(ctx)
    dist = np.min(np.linalg.norm(pts[:, None] - centres[None, :2], axis=2), axis=1)
    assert set(rows(ctx.pool.alive_points())) == set(rows(pts[dist > cfg.d_b]))
    assert set(rows(near[16:])) <= set(rows(ctx.pool.alive_points()))  # around the non-boundary run


# --- eq. 12: adaptive tolerance ----------------------------------------------------------------


@pytest.mark.parametrize("d_t, eps_ref", [(0.5, 0.05), (2.0, 0.1), (0.3, 1.0)])
def test_adaptive_tolerance_is_abs_d_t_rbar_clipped_to_0_2_and_5_eps_ref(d_t, eps_ref):
    cfg = Algorithm1Config(d_t=d_t)
    rbar = np.concatenate([np.linspace(-20 * eps_ref / d_t, 20 * eps_ref / d_t, 801), [0.0]])
    eps = adaptive_tolerance(rbar, eps_ref, cfg)
    lo, hi = 0.2 * eps_ref, 5.0 * eps_ref
    raw = np.abs(d_t) * np.abs(rbar)
    inside = (raw > lo) & (raw < hi)
    assert inside.any() and (raw < lo).any() and (raw > hi).any()
    np.testing.assert_allclose(eps[inside], raw[inside], rtol=1e-15, atol=0)
    np.testing.assert_allclose(eps[raw <= lo], lo, rtol=1e-15, atol=0)
    np.testing.assert_allclose(eps[raw >= hi], hi, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(adaptive_tolerance(-rbar, eps_ref, cfg), eps)  # the sign of rbar does not matter


def test_critic_samplers_set_eq_12_from_the_critic_and_eps_max_before_it_has_data():
    ctx = context(CandidatePool(2, 50, np.random.default_rng(3)))
    sampler = GreedyACSampler()
    sampler.start(ctx)
    x = np.random.default_rng(4).uniform(-1, 1, size=(30, 2))
    np.testing.assert_array_equal(sampler.tolerance(x, ctx), np.full(30, 5.0 * EPS_REF))
    sampler.observe(x[:5], -np.abs(x[:5, 0]), np.full(5, EPS_REF), ctx)
    rbar = sampler.critic_estimate(x)
    np.testing.assert_array_equal(rbar, sampler.sac.predict_reward(x))
    np.testing.assert_array_equal(sampler.tolerance(x, ctx), adaptive_tolerance(rbar, EPS_REF))


@pytest.mark.parametrize("sampler_cls", [RandomSampler, GreedySampler])
def test_fixed_tolerance_samplers_answer_eps_ref(sampler_cls):
    ctx = context(CandidatePool(2, 50, np.random.default_rng(5)), StubSVC(lambda x: x[:, 0]))
    sampler = sampler_cls()
    sampler.start(ctx)
    assert sampler.critic_estimate(np.zeros((3, 2))) is None
    np.testing.assert_array_equal(sampler.tolerance(np.zeros((3, 2)), ctx), np.full(3, EPS_REF))


# --- full fits on bar2 with a small pool --------------------------------------------------------

SAMPLERS = ("random", "greedy", "greedy_ac", "sac")
BUDGET = 40
SMALL_POOL = 30  # fewer points than runs: every fit refills its pool at least once


@pytest.fixture(scope="module")
def bar2_fits():
    problem = get_problem("bar2", eps_ref=EPS_REF)
    config = TrainConfig(budget_runs=BUDGET, eps_ref=EPS_REF, pool_size=SMALL_POOL, check_size=200, critic_steps=100)
    # the loop alone (`training.algorithm1.run`, what `fit` runs first): these tests read only its runs
    return {name: run(problem, make_sampler(name), config, seed=0) for name in SAMPLERS}


@pytest.mark.parametrize("name", SAMPLERS)
def test_a_fit_never_runs_the_same_input_twice(bar2_fits, name):
    x = np.asarray(bar2_fits[name].history.x_unit)
    assert x.shape == (BUDGET, 2)
    assert len(np.unique(x, axis=0)) == BUDGET, "a pool point was used twice"
    assert np.all(np.abs(x) <= 1.0)


@pytest.mark.parametrize("name", ["random", "greedy"])
def test_fixed_tolerance_fits_run_at_exactly_eps_ref(bar2_fits, name):
    eps = np.asarray(bar2_fits[name].history.eps)
    assert np.all(eps == EPS_REF)


@pytest.mark.parametrize("name", ["greedy_ac", "sac"])
def test_adaptive_fits_keep_tolerances_in_bounds_and_follow_eq_12(bar2_fits, name):
    hist = bar2_fits[name].history
    eps = np.asarray(hist.eps)
    rbar = np.asarray(hist.rbar_before, float)
    lo, hi = 0.2 * EPS_REF, 5.0 * EPS_REF
    assert np.all(eps >= lo * (1 - 1e-12)) and np.all(eps <= hi * (1 + 1e-12)), (eps.min(), eps.max())
    assert len(np.unique(eps)) > 1, "the tolerance never adapted"
    known = np.isfinite(rbar)
    assert known.sum() >= BUDGET // 2
    np.testing.assert_allclose(eps[known], np.clip(Algorithm1Config().d_t * np.abs(rbar[known]), lo, hi), rtol=1e-12)
    np.testing.assert_allclose(eps[~known], hi, rtol=1e-12)  # no critic yet: the loosest tolerance


# --- the registry --------------------------------------------------------------------------------


def test_the_registry_names_every_sampler_and_builds_each_afresh():
    assert set(REGISTRY) == {"random", "greedy", "greedy_ac", "sac", "sac_paper", "basudhar_missoum",
                             "gp_straddle", "skactiveml_us", "qoi_akmcs", "akmcs_cover", "akmcs_fixed"}
    for name in REGISTRY:
        a, b = make_sampler(name), make_sampler(name)
        assert a.name == name and a is not b
    with pytest.raises(ConfigError, match="'nope' is not a sampler"):
        make_sampler("nope")


def test_a_sampler_whose_optional_package_is_missing_says_what_to_install():
    factory = missing_dependency("skactiveml_us", "scikit-activeml")
    with pytest.raises(ConfigError, match=r"'skactiveml_us' needs the optional package scikit-activeml.*pip install scikit-activeml"):
        factory()
