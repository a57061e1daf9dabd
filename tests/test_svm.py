"""The tolerance-aware SVM weights: P(label wrong) of a run from its own noise, and the fit."""

from __future__ import annotations

import numpy as np
import pytest

from training.problems import get_problem
from training.svm import SVMConfig, fit_svm, label_flip_prob


@pytest.mark.parametrize("name", ["bar2", "quadrotor"])
def test_label_flip_probability_matches_the_simulator_noise(name):
    """A Monte Carlo check: for a run observed at tolerance eps, rerunning the simulator at the same
    input flips the sign of f_hat about as often as Phi(-|m| / sigma_m) says (tolerance that can fail)."""
    problem = get_problem(name)
    rng = np.random.default_rng(3)
    a = problem.box.uniform(4000, rng)
    m = problem.true_margin(a)
    a = a[np.abs(m) < 0.1][:40]  # near the boundary, where flips happen
    eps = np.full(len(a), 0.05)
    truth_q = problem.truth(a)
    p = label_flip_prob(problem.envelope, truth_q, eps)  # from the noise-free QoIs: the exact flip rate
    reps = 2000
    flips = np.zeros(len(a))
    valid_true = problem.envelope.f_hat(truth_q) >= 0
    for _ in range(reps // 100):
        res = problem.run(np.repeat(a, 100, axis=0), np.repeat(eps, 100), rng)
        v = (problem.envelope.f_hat(res.qois) >= 0).reshape(len(a), 100)
        flips += (v != valid_true[:, None]).sum(axis=1)
    rate = flips / reps
    # the binding limit dominates the flips; a second limit close by can only add to them
    assert np.mean(np.abs(rate - p)) < 0.03
    assert np.corrcoef(rate, p)[0, 1] > 0.9


def test_a_nan_qoi_has_no_flip_probability_and_far_runs_none():
    problem = get_problem("bar2")
    a = problem.box.uniform(50, np.random.default_rng(0))
    q = problem.truth(a)
    q[0, 0] = np.nan
    p = label_flip_prob(problem.envelope, q, np.full(50, 0.05))
    assert p[0] == 0.0 and np.all((p >= 0) & (p <= 0.5))
    far = np.abs(problem.envelope.f_hat(q)) > 0.5
    assert np.all(p[far & ~np.isnan(q).any(axis=1)] < 1e-6)


def test_flip_weights_trust_a_label_less_the_likelier_it_is_wrong():
    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, size=(60, 2))
    valid = x[:, 0] > 0
    p_wrong = np.where(np.abs(x[:, 0]) < 0.1, 0.45, 0.0)
    svc_flip = fit_svm(x, valid, np.full(60, 0.05), 0.05, SVMConfig(weighting="flip"), p_wrong=p_wrong)
    w = np.maximum(1 - 2 * p_wrong, SVMConfig().min_weight)
    w = w / w.mean()
    # a soft-margin SVM bounds each dual coefficient by C * weight: doubtful runs pull less
    alpha = np.zeros(60)
    alpha[svc_flip.support_] = np.abs(svc_flip.dual_coef_[0])
    assert np.all(alpha <= SVMConfig().C * w + 1e-9)
    assert np.any(alpha[p_wrong > 0] > 0)
    # without p_wrong the flip weighting falls back to the tolerance weighting
    a = fit_svm(x, valid, np.full(60, 0.05), 0.05, SVMConfig(weighting="flip"))
    b = fit_svm(x, valid, np.full(60, 0.05), 0.05, SVMConfig(weighting="tolerance"))
    np.testing.assert_array_equal(a.dual_coef_, b.dual_coef_)
    assert fit_svm(x, np.ones(60, bool), np.full(60, 0.05), 0.05) is None  # one class: no boundary yet
