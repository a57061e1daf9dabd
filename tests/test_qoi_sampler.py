"""``qoi_akmcs``'s regression: with ``log_positive`` an all-positive QoI is regressed as ``log q``
and mapped back; a QoI with a non-positive run from the first fit on is left as it is, so such a
fit is the one without the option."""

from __future__ import annotations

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
    assert s._log.tolist() == [True]
    x = np.random.default_rng(5).uniform(-1.0, 1.0, size=(500, 2))
    q_true = problem.truth(problem.box.from_unit(x))[:, 0]
    mq, sq = s._qois(x, True)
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
    assert not on._log.any()
    np.testing.assert_array_equal(on.X_, off.X_)
    np.testing.assert_array_equal(on.eps_, off.eps_)
    x = np.random.default_rng(6).uniform(-1.0, 1.0, size=(200, on.X_.shape[1]))
    np.testing.assert_array_equal(on.regression(x), off.regression(x))
