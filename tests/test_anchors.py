"""Tests of the anchor samplers (training/anchors.py): Basudhar-Missoum's max-min and anti-locking
samples, its schedule and stopping rule, the GP straddle rule, scikit-activeml uncertainty sampling,
and each anchor end-to-end through the trainer."""

from __future__ import annotations

import numpy as np
import pytest

from training.algorithm1 import Context, TrainConfig, run
from training.anchors import (
    AnchorError,
    BasudharMissoumSampler,
    BMConfig,
    GPStraddleSampler,
    SkactivemlUncertaintySampler,
    anti_lock_centre,
    anti_lock_pick,
    bm_converged,
    max_min_pick,
    straddle_scores,
    to_codes_space,
)
from training.pool import CandidatePool
from training.problems import get_problem
from training.samplers import SAMPLERS
from training.trainer import fit

ANCHORS = ("basudhar_missoum", "gp_straddle", "skactiveml_us")


def _context(pool_size: int = 400, seed: int = 0) -> Context:
    rng = np.random.default_rng(seed)
    return Context(2, CandidatePool(2, pool_size, np.random.default_rng(seed + 100)), rng, 0.05)


def _feed(sampler, ctx, x: np.ndarray, f_hat: np.ndarray) -> None:
    """What the trainer does after a batch of runs: set the signed margins, then observe."""
    ctx.last_f_hat = np.asarray(f_hat, float)
    sampler.observe(x, -np.abs(f_hat), np.full(len(x), ctx.eps_ref), ctx)
    ctx.runs += len(x)


def _grid(n: int = 4, lo: float = -0.8, hi: float = 0.8) -> np.ndarray:
    g = np.linspace(lo, hi, n)
    return np.array([(a, b) for a in g for b in g])


# ----------------------------------------------------------------------------- max-min sample


def test_max_min_pick_takes_the_candidate_farthest_from_its_nearest_sample():
    samples = np.array([[0.0, 0.1], [0.0, 0.6], [1.0, 1.0]])
    # distances to the nearest sample: 0.1, 0.1, 0.3, 0.25; the last is farthest from the centroid
    candidates = np.array([[0.0, 0.0], [0.0, 0.5], [0.0, 0.9], [1.0, 0.75]])
    assert max_min_pick(candidates, samples) == 2


def test_bm_max_min_sample_is_the_farthest_of_the_least_ambiguous_pool_points():
    ctx = _context()
    bm = BasudharMissoumSampler()
    bm.start(ctx)
    x = _grid()
    _feed(bm, ctx, x, x[:, 0] - 0.1)  # boundary x0 = 0.1
    alive = ctx.pool.alive_indices()
    pts01 = to_codes_space(ctx.pool.points[alive])
    s = bm.svm_.decision_function(pts01)
    cand = np.argsort(np.abs(s), kind="stable")[:30]
    d = np.min(np.linalg.norm(pts01[cand][:, None, :] - to_codes_space(x)[None], axis=2), axis=1)
    assert np.sort(d)[-1] > np.sort(d)[-2]  # a unique answer
    expected = ctx.pool.points[alive[cand[np.argmax(d)]]]

    got = bm.propose(1, ctx)
    assert bm.kinds_[-1] == "mm"
    np.testing.assert_array_equal(got[0], expected)
    assert not ctx.pool.alive[alive[cand[np.argmax(d)]]]  # taken out of the pool
    # a far pool point off the boundary was not a candidate
    far = np.argmax(np.min(np.linalg.norm(pts01[:, None, :] - to_codes_space(x)[None], axis=2), axis=1))
    assert far not in cand


# ------------------------------------------------------------------------- anti-locking sample


def test_anti_lock_centre_and_side_on_a_hand_made_case():
    x_plus = np.array([[0.5, 0.5], [0.55, 0.1]])
    x_minus = np.array([[0.0, 0.0]])
    candidates = np.array([[0.5, 0.45], [0.5, 0.0], [0.1, 0.0]])
    # d_plus = 0.05, 0.11, 0.45; d_minus = 0.67, 0.5, 0.1: (d_minus - d_plus)^2 is largest for the first
    k, R, c = anti_lock_centre(candidates, x_plus, x_minus)
    assert k == 0
    assert c == 1  # nearer a +1 sample: the -1 side is under-represented
    assert R == pytest.approx((np.hypot(0.5, 0.45) - 0.05) / 4)


def test_anti_lock_pick_is_the_least_c_s_inside_the_ball_with_a_nearest_fallback():
    points = np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.15], [0.9, 0.9]])
    s = np.array([0.0, -0.2, -0.5, -3.0])  # the most negative lies outside the ball
    assert anti_lock_pick(points, s, np.zeros(2), 0.2, c=1) == 2
    assert anti_lock_pick(points, s, np.zeros(2), 0.2, c=-1) == 0
    assert anti_lock_pick(points[1:], s[1:], np.zeros(2), 0.05, c=1) == 0  # empty ball: nearest


@pytest.mark.parametrize("crowded", [1, -1])
def test_bm_anti_locking_sample_goes_into_the_under_represented_side(crowded):
    """Many samples of class ``crowded`` hug the boundary x0 = 0, the other class has two far away:
    the anti-locking sample must land on the other side (own SVM and truth agree)."""
    ctx = _context(pool_size=2000)
    bm = BasudharMissoumSampler(BMConfig(schedule=("al",)))
    bm.start(ctx)
    g = np.linspace(-0.9, 0.9, 10)
    near = np.column_stack([crowded * np.full(10, 0.08), g])
    near = np.vstack([near, np.column_stack([crowded * np.full(10, 0.3), g])])
    far = np.array([[-crowded * 0.9, -0.5], [-crowded * 0.9, 0.5]])
    x = np.vstack([near, far])
    _feed(bm, ctx, x, x[:, 0])  # valid iff x0 >= 0
    got = bm.propose(1, ctx)[0]
    assert bm.kinds_[-1] == "al"
    assert np.sign(bm.svm_.decision_function(to_codes_space(got[None]))[0]) == -crowded
    assert np.sign(got[0]) == -crowded


# ------------------------------------------------------------------ schedule, end to end, stop rule


def _checked(cls):
    """The sampler, made to verify that every proposal is an alive pool point that then leaves it."""

    class Checked(cls):
        def propose(self, n, ctx):
            points, alive = ctx.pool.points.copy(), ctx.pool.alive.copy()
            x = super().propose(n, ctx)
            for row in x:
                hit = np.flatnonzero((points == row).all(axis=1))
                assert hit.size == 1 and alive[hit[0]], "proposed a point that was not alive in the pool"
                assert not ctx.pool.alive[hit[0]], "a proposed point stayed in the pool"
            return x

    return Checked


@pytest.fixture(scope="module")
def bar2():
    return get_problem("bar2")


@pytest.mark.parametrize("name", ANCHORS)
def test_every_anchor_runs_through_the_trainer_and_never_reuses_a_point(name, bar2):
    sampler = _checked(SAMPLERS[name])()
    config = TrainConfig(budget_runs=40, pool_size=3000, critic_steps=40, sampler_convergence=False)
    result = fit(bar2, sampler, config, seed=1)
    x = np.asarray(result.history.x_unit)
    assert result.runs == 40 and len(x) == 40
    assert len(np.unique(x, axis=0)) == 40
    assert np.all(np.asarray(result.history.eps) == 0.05)  # fixed tolerance eps_ref
    err = np.mean(result.model.predict_valid(bar2.test_set) != bar2.test_labels)
    assert err < 0.15  # learned something: bar2's invalid share is 54 %
    if name == "basudhar_missoum":
        kinds = sampler.kinds_
        first = kinds.index("mm")
        assert first >= 10 and set(kinds[:first]) == {"init"}
        assert kinds[first:] == (["mm", "mm", "al"] * 20)[: 40 - first]
        assert len(sampler.r_history_) >= 3 and all(0 <= r <= 1 for r in sampler.r_history_)


def test_the_trainer_stops_when_basudhar_missoum_converges(bar2):
    sampler = BasudharMissoumSampler()
    result = run(bar2, sampler, TrainConfig(budget_runs=200, pool_size=3000), seed=1)  # the loop `fit` runs first
    assert result.runs < 200 and sampler.converged
    assert sampler.kinds_.count("mm") >= 2 and sampler.kinds_.count("al") >= 1  # a full cycle first
    assert len(sampler.r_history_) == len([k for k in sampler.kinds_ if k != "init"])  # one rate per adaptive sample


def test_anchors_are_registered_with_the_trainer_samplers():
    from training.samplers import make_sampler

    assert isinstance(make_sampler("basudhar_missoum"), BasudharMissoumSampler)
    assert isinstance(make_sampler("gp_straddle"), GPStraddleSampler)
    assert isinstance(make_sampler("skactiveml_us"), SkactivemlUncertaintySampler)


def test_a_refit_with_the_same_seed_proposes_the_same_runs(bar2):
    cfg = TrainConfig(budget_runs=20, pool_size=2000)
    a = run(bar2, BasudharMissoumSampler(), cfg, seed=3).history.x_unit  # the loop `fit` runs first: its runs
    b = run(bar2, BasudharMissoumSampler(), cfg, seed=3).history.x_unit
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_bm_converged_on_a_decaying_rate():
    k = np.arange(1, 61)
    noise = np.random.default_rng(0).normal(0, 2e-4, k.size)
    r = np.clip(0.3 * np.exp(-0.2 * k) + noise, 0, None)
    assert bm_converged(r)
    assert not bm_converged(r[:10])  # fitted rate 0.3 e^-2 = 0.04: still moving


def test_bm_converged_needs_both_a_small_rate_and_a_flat_slope():
    r = np.exp(-np.arange(1, 9.0))
    assert not bm_converged(r[:6])  # rate 2.5e-3 < 4e-3 but slope -2.5e-3 < -5e-4
    assert bm_converged(r[:8])  # rate 3.4e-4, slope -3.4e-4


@pytest.mark.parametrize("r", [[0.05] * 50, list(np.linspace(0.001, 0.1, 40)), [0.0, 0.0], [0.3, 0.1, 0.01, 0.2] * 10])
def test_bm_not_converged_without_decay_or_before_the_third_rate(r):
    assert not bm_converged(r)


def test_bm_converged_when_nothing_changes_any_more():
    assert bm_converged([0.2, 0.05, 0.0, 0.0, 0.0, 0.0])


# ------------------------------------------------------------------------------- GP straddle


def test_straddle_score_trades_uncertainty_against_distance_to_the_level():
    mu, sd = np.array([0.0, 0.3, -0.05]), np.array([0.01, 0.5, 0.01])
    np.testing.assert_allclose(straddle_scores(mu, sd), [0.0196, 0.68, -0.0304])
    assert np.argmax(straddle_scores(mu, sd)) == 1


def test_straddle_picks_the_most_ambiguous_pool_point():
    ctx = _context(pool_size=2000)
    gp = GPStraddleSampler()
    gp.start(ctx)
    x = _grid(6, -0.9, 0.9)
    _feed(gp, ctx, x, 0.5 * x[:, 0] + 0.2 * x[:, 1] ** 2 - 0.1)
    alive = ctx.pool.alive_indices()
    got = gp.propose(1, ctx)[0]
    mu, sd = gp.gp_.predict(ctx.pool.points[alive], return_std=True)
    score = straddle_scores(mu, sd)
    np.testing.assert_array_equal(got, ctx.pool.points[alive[np.argmax(score)]])
    truth = 0.5 * got[0] + 0.2 * got[1] ** 2 - 0.1
    assert abs(truth) < 0.05  # on the level set, not merely uncertain


def test_observe_without_the_signed_margins_is_a_named_error():
    ctx = _context()
    gp = GPStraddleSampler()
    gp.start(ctx)
    ctx.last_f_hat = None
    with pytest.raises(AnchorError, match="last_f_hat"):
        gp.observe(np.zeros((1, 2)), np.zeros(1), np.full(1, 0.05), ctx)


# ------------------------------------------------------------------ scikit-activeml uncertainty


def test_skactiveml_uncertainty_sampling_queries_near_the_boundary():
    ctx = _context(pool_size=2000)
    us = SkactivemlUncertaintySampler()
    us.start(ctx)
    x = _grid(5, -0.9, 0.9)
    _feed(us, ctx, x, x[:, 0] + 0.5 * x[:, 1] - 0.1)
    picks = np.vstack([us.propose(1, ctx) for _ in range(3)])
    assert np.all(np.abs(picks[:, 0] + 0.5 * picks[:, 1] - 0.1) < 0.2)  # a uniform pick: ~30 % chance each


def test_skactiveml_waits_for_two_runs_of_each_class():
    ctx = _context()
    us = SkactivemlUncertaintySampler()
    us.start(ctx)
    x = _grid(4)
    f = np.where(np.arange(16) == 5, 1.0, -1.0)  # one valid run only
    _feed(us, ctx, x, f)
    assert us.in_initial_design()
    _feed(us, ctx, np.array([[0.95, 0.95]]), np.array([0.5]))
    assert not us.in_initial_design()
