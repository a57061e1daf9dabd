"""The additive kernel of the ``gp_additive`` regression (training.gp_kernels)."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
from sklearn.base import clone

from training.classifier import qoi_gp
from mavguard.svm_model import kumaraswamy_warp
from training.gp_kernels import AdditiveRBF, additive_kernel, qoi_kernel
from training.problems import get_problem


def _kernel(fixed: str | None = None, warped: bool = False) -> AdditiveRBF:
    bounds = {"amplitude_bounds": "fixed"} if fixed == "amplitude" else {"length_scale_bounds": "fixed"} if fixed == "length" else {}
    warp = dict(warp_p=np.array([0.4, 1.0, 2.2]), warp_q=np.array([1.7, 0.6, 1.0]), warp_bounds=(0.2, 5.0)) if warped else {}
    return AdditiveRBF(np.array([0.5, 1.5, 0.2]), np.array([0.3, 1.0, 2.5]), **warp, **bounds)


def _warp(x, p, q):
    return 2 * (1 - (1 - ((x + 1) / 2) ** p) ** q) - 1


def test_the_kernel_is_a_sum_of_one_input_rbfs():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-1, 1, (7, 3)), rng.uniform(-1, 1, (5, 3))
    a, length = np.array([0.5, 1.5, 0.2]), np.array([0.3, 1.0, 2.5])
    p, q = np.array([0.4, 1.0, 2.2]), np.array([1.7, 0.6, 1.0])
    for k, (wx, wy) in ((_kernel(), (x, y)), (_kernel(warped=True), (_warp(x, p, q), _warp(y, p, q)))):
        by_hand = sum(a[i] * np.exp(-0.5 * ((wx[:, i, None] - wy[None, :, i]) / length[i]) ** 2) for i in range(3))
        np.testing.assert_allclose(k(x, y), by_hand, rtol=1e-12)
        np.testing.assert_allclose(k(x), k(x, x), rtol=1e-12)
        np.testing.assert_allclose(k.diag(x), np.diag(k(x)), rtol=1e-12)
        assert np.linalg.eigvalsh(k(rng.uniform(-1, 1, (40, 3)))).min() > -1e-10  # a covariance
    assert _kernel().is_stationary() and not _kernel(warped=True).is_stationary()


def test_the_warped_kernel_is_the_plain_one_of_the_warped_inputs_and_no_warp_at_one():
    x = np.random.default_rng(4).uniform(-1, 1, (30, 3))
    a, length = np.array([0.5, 1.5, 0.2]), np.array([0.3, 1.0, 2.5])
    p, q = np.array([0.4, 1.0, 2.2]), np.array([1.7, 0.6, 1.0])
    z = kumaraswamy_warp(x, p, q)  # the daemon's warp (mavguard.svm_model), the one the SVM is fitted in
    np.testing.assert_allclose(_kernel(warped=True)(x), AdditiveRBF(a, length)(z), rtol=1e-12)
    at_one = AdditiveRBF(np.ones(3), np.ones(3), np.ones(3), np.ones(3), warp_bounds=(0.2, 5.0))
    np.testing.assert_allclose(at_one(x), AdditiveRBF(np.ones(3), np.ones(3))(x), atol=1e-12)


@pytest.mark.parametrize("warped", [False, True])
@pytest.mark.parametrize("fixed", [None, "amplitude", "length"])
def test_the_gradient_is_the_derivative_in_log_theta(fixed, warped):
    x = np.random.default_rng(1).uniform(-1, 1, (9, 3))
    k = _kernel(fixed, warped)
    K, grad = k(x, eval_gradient=True)
    assert grad.shape == (9, 9, len(k.theta)) == (9, 9, (3 if fixed else 6) + (6 if warped else 0))
    h = 1e-6
    for j in range(len(k.theta)):
        step = np.zeros(len(k.theta))
        step[j] = h
        numeric = (k.clone_with_theta(k.theta + step)(x) - k.clone_with_theta(k.theta - step)(x)) / (2 * h)
        np.testing.assert_allclose(grad[:, :, j], numeric, rtol=1e-5, atol=1e-9)
    with pytest.raises(ValueError, match="Y is None"):
        k(x, x, eval_gradient=True)


def test_scikit_learn_clones_it_and_round_trips_its_hyper_parameters():
    k = additive_kernel(4)
    c = clone(k)
    np.testing.assert_array_equal(c.theta, k.theta)
    assert len(k.theta) == 4 * 4 + 1  # an amplitude, a length scale and two warp exponents per input, and the white term
    assert len(additive_kernel(4, warp=False).theta) == 4 + 4 + 1
    moved = k.clone_with_theta(k.theta + 0.25)
    np.testing.assert_allclose(moved.theta, k.theta + 0.25)
    x = np.random.default_rng(2).uniform(-1, 1, (6, 4))
    assert not np.allclose(moved(x), k(x))


def bar10_runs(n: int = 150, seed: int = 3):
    """bar10 and ``n`` random runs of it at sigma0: the problem, the unit inputs, QoIs and tolerances."""
    p = get_problem("bar10")
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (n, 10))
    eps = np.full(n, 0.05)
    return p, x, np.asarray(p.run(p.box.from_unit(x), eps, rng).qois, float), eps


def test_an_additive_qoi_is_learned_from_fewer_runs_than_the_ard_rbf_needs_and_fewer_still_warped():
    # bar10's u = sum(l_i / E_i): ten one-input curves; on 150 random runs at sigma0 the ARD RBF
    # takes much of what it misses for noise
    p, x, q, eps = bar10_runs()
    test = p.box.to_unit(p.test_set)

    def misclassified(kernel):
        g = qoi_gp(x, q, eps, seed=0, kernel=kernel)
        return float(np.mean((p.envelope.f_hat(g(test)) >= 0) != p.test_labels))

    ard, plain, warped = misclassified(qoi_kernel), misclassified(partial(additive_kernel, warp=False)), misclassified(additive_kernel)
    assert plain < 0.6 * ard, (plain, ard)
    # each 1 / E_i is steep at small E_i and flat elsewhere: one length scale per input cannot follow
    # it, the warped input can (seed 3: ARD 16.9 %, the plain sum 6.6 %, warped 3.5 %)
    assert warped < 0.75 * plain, (warped, plain)
