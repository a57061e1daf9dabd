"""``qoi_akmcs``'s regression: with ``log_positive`` an all-positive QoI is regressed as ``log q``
and mapped back; a QoI with a non-positive run from the first fit on is left as it is, so such a
fit is the one without the option."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from training.algorithm1 import TrainConfig, run
from training.problems import get_problem
from training.qoi_sampler import QoIAKMCSConfig, QoIAKMCSSampler


def _loop(problem_name: str, log_positive: bool, runs: int = 20, seed: int = 0):
    problem = get_problem(problem_name, eps_ref=0.05)
    sampler = QoIAKMCSSampler(QoIAKMCSConfig(log_positive=log_positive))
    run(problem, sampler, TrainConfig(budget_runs=runs, eps_ref=0.05, pool_size=2000, check_size=200), seed)
    return problem, sampler


def test_an_all_positive_qoi_is_regressed_in_log_and_mapped_back_to_its_units():
    problem, s = _loop("bar2", True)
    assert s.log_space_.tolist() == [True]
    x = np.random.default_rng(5).uniform(-1.0, 1.0, size=(500, 2))
    q_true = problem.truth(problem.box.from_unit(x))[:, 0]
    mq, sq = s.qoi_posterior(x, True)
    assert np.all(mq[:, 0] > 0)  # exp of the log-space mean: never a non-positive displacement
    assert 0.8 < np.median(mq[:, 0] / q_true) < 1.25  # in u's units (log u is negative here)
    assert np.corrcoef(mq[:, 0], q_true)[0, 1] > 0.9
    mu, sig = s.margin_posterior(x)
    assert np.all(sig > 0) and np.allclose(mu, problem.envelope.f_hat(mq))
    assert np.allclose(s.regression(x), problem.envelope.f_hat(mq))


@pytest.mark.parametrize("name", ["multimodal", "quadrotor"])
def test_a_sign_changing_qoi_fits_exactly_as_without_the_option(name):
    _, on = _loop(name, True)
    _, off = _loop(name, False)
    assert not on.log_space_.any()
    np.testing.assert_array_equal(on.X_, off.X_)
    np.testing.assert_array_equal(on.eps_, off.eps_)
    x = np.random.default_rng(6).uniform(-1.0, 1.0, size=(200, on.X_.shape[1]))
    np.testing.assert_array_equal(on.regression(x), off.regression(x))


# --- akmcs_cover: qoi_akmcs with a space-filling share -------------------------------------------


def _cover_loop(runs: int = 40, seed: int = 0, batch: int = 1, base=None, config=None):
    from training.qoi_sampler import QoIAKMCSCoverSampler

    problem = get_problem("bar2", eps_ref=0.05)
    seen = []

    class Spy(base or QoIAKMCSCoverSampler):  # records how many runs each process was conditioned on at each run
        def observe(self, x_unit, reward, eps, ctx):
            super().observe(x_unit, reward, eps, ctx)
            seen.append(None if self.gps_ is None else len(self.gps_[0].X_train_))

    sampler = Spy() if config is None else Spy(config)
    res = run(problem, sampler, TrainConfig(budget_runs=runs, eps_ref=0.05, pool_size=20_000, check_size=200, batch=batch), seed)
    return sampler, res, seen


def test_cover_runs_the_sobol_design_first_then_one_sobol_run_in_every_explore_every():
    from scipy.stats import qmc

    s, res, seen = _cover_loop()
    c = s.config
    n0 = max(c.initial_design, round(c.initial_fraction * 40))  # at least the uniform design's 10
    assert s.design_runs == n0
    x = np.asarray(res.history.x_unit)
    eps = np.asarray(res.history.eps)
    sobol = 2.0 * qmc.Sobol(2, scramble=True, seed=np.random.default_rng([s.seed, 1])).random(16) - 1.0
    explore = list(range(n0)) + [i for i in range(n0, 40) if (i - n0) % c.explore_every == c.explore_every - 1]
    assert len(explore) == n0 + (40 - n0) // c.explore_every
    # each snapped to its nearest pool point (eq. 13): 20,000 points in [-1, 1]^2 are ~0.014 apart
    assert np.max(np.linalg.norm(x[explore] - sobol[: len(explore)], axis=1)) < 0.05
    np.testing.assert_allclose(eps[:n0], c.eps_max_factor * 0.05)  # nothing regressed yet: the loosest
    # the processes are fitted once the design is in, then conditioned on every run as it comes
    assert seen[: n0 - 1] == [None] * (n0 - 1) and seen[n0 - 1:] == list(range(n0, 41))


def test_cover_keeps_a_batch_apart_from_the_runs_in_flight():
    from training.sampler import pending_radius

    s, res, _ = _cover_loop(runs=30)
    ctx = s.ctx
    pending = np.asarray(res.history.x_unit)[-3:]  # stand-ins for runs in flight, at the boundary
    picks = s.propose_batch(4, ctx, pending)
    assert picks.shape == (4, 2)
    r = pending_radius(30, 2)
    u_picks = [j for j in range(4) if (ctx.runs + 3 + j - s.design_runs) % s.config.explore_every != s.config.explore_every - 1]
    for j in u_picks:
        others = np.vstack([pending, picks[:j]])
        assert np.min(np.linalg.norm(others - picks[j], axis=1)) >= r


def test_cover_tolerance_is_eq12_bounded_with_no_sigma_floor():
    from training.qoi_sampler import COVER_CONFIG

    s, res, _ = _cover_loop(runs=20)
    c, ctx = s.config, s.ctx
    assert c == COVER_CONFIG and c.sigma_factor == 0.0
    x = np.random.default_rng(7).uniform(-1.0, 1.0, size=(2000, 2))
    mu, sig = s.margin_posterior(x)
    eps = s.tolerance(x, ctx)
    lo, hi = c.eps_min_factor * 0.05, c.eps_max_factor * 0.05
    np.testing.assert_allclose(eps, np.clip(c.d_t * np.abs(mu), lo, hi))  # eq. 12: bound(|d_t rbar|, eps_min, eps_max)
    # inputs where qoi_akmcs's floor (sigma_factor 1) would loosen the run: the cover's keeps eq. 12's
    looser = np.clip(np.maximum(c.d_t * np.abs(mu), sig), lo, hi) > eps
    assert looser.any()


def test_akmcs_fixed_is_the_cover_with_every_run_at_eps_ref():
    from training.qoi_sampler import QoIAKMCSFixedSampler

    cover, cover_res, _ = _cover_loop(runs=30)
    fixed, res, _ = _cover_loop(runs=30, base=QoIAKMCSFixedSampler)
    assert fixed.name == "akmcs_fixed" and fixed.design_runs == cover.design_runs
    eps = np.asarray(res.history.eps)
    np.testing.assert_array_equal(eps, np.full(30, 0.05))  # no run looser than sigma0: its cost is its run count
    assert len(np.unique(cover_res.history.eps)) > 1  # where the cover's tolerance adapts
    n0 = fixed.design_runs  # the same Sobol design first
    np.testing.assert_array_equal(np.asarray(res.history.x_unit)[:n0], np.asarray(cover_res.history.x_unit)[:n0])
