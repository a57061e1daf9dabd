"""An SVM that warps its inputs (mavguard.svm_model.kumaraswamy_warp, model format version 4)
wherever mavguard reads the model's classifier: its decision, the model file, the factored kernel
and the selector's decisions; and the trainer's SVM fitted in the warp its regression learned."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.svm import SVC
from test_gp_kernels import bar10_runs

from mavguard.errors import ModelFileError
from mavguard.model import EnvelopeModel, SVMIntersection, SVMParams, load_model, model_from_bytes, save_model
from mavguard.model_file import encode
from mavguard.svm_kernel import DEC_GUARD, factored_kernel
from mavguard.svm_model import kumaraswamy_warp
from training.classifier import RegressionSVMConfig, fit_to_regression, qoi_gp
from training.gp_kernels import additive_kernel, fitted_warp, kumaraswamy_unwarp
from training.problems import get_problem

WARP = np.array([[0.4, 1.0, 2.2, 0.7, 1.0, 3.0], [1.7, 1.0, 0.6, 2.5, 1.0, 1.2]])
"""Exponents ``[p, q]`` of the quadrotor's six inputs: two not warped, the others each way."""


@pytest.fixture(scope="module")
def problem():
    return get_problem("quadrotor")


def _svm(problem, warp=WARP, seed: int = 0, qoi: int = 0, scale=None) -> SVMParams:
    """An RBF SVM fitted, in the warped box, to the truth's limits on QoI ``qoi`` at seeded inputs."""
    box, env = problem.box, problem.envelope
    a = box.uniform(600, np.random.default_rng(seed))
    name = env.qois[qoi]
    ok = np.all([lim.margin(problem.truth(a)[:, qoi]) >= 0 for lim in env.limits if lim.qoi == name], axis=0)
    z = kumaraswamy_warp(box.to_unit(a), *warp)
    svc = SVC(kernel="rbf", C=100.0, gamma=0.5).fit(z * (1.0 if scale is None else scale), np.where(ok, 1, -1))
    return SVMParams.from_sklearn(svc, scale, warp)


def _model(problem, quadrotor_model, svm) -> EnvelopeModel:
    return EnvelopeModel(problem.box, problem.envelope, svm, quadrotor_model.critic, dict(quadrotor_model.error_stats),
                         {"problem": "quadrotor", "sampler": "test-warp", "seed": 0})


def test_the_warp_maps_the_box_onto_itself_in_order_and_unwarps():
    x = np.linspace(-1, 1, 101)[:, None].repeat(6, axis=1)
    z = kumaraswamy_warp(x, *WARP)
    np.testing.assert_allclose(z[[0, -1]], [[-1] * 6, [1] * 6], atol=1e-12)
    assert np.all(np.diff(z, axis=0) > 0)
    np.testing.assert_allclose(z[:, [1, 4]], x[:, [1, 4]], atol=1e-12)  # p = q = 1: the identity
    np.testing.assert_allclose(kumaraswamy_unwarp(z, *WARP), x, atol=1e-9)
    np.testing.assert_array_equal(kumaraswamy_warp(x * 1.5, *WARP), kumaraswamy_warp(np.clip(x * 1.5, -1, 1), *WARP))


def test_the_decision_is_the_svc_s_in_the_warped_box(problem):
    rng = np.random.default_rng(1)
    box = problem.box
    a = box.to_unit(box.uniform(300, rng))
    scale = np.array([0.3, 1.0, 0.3, 1.0, 0.5, 1.0])
    svm = _svm(problem, scale=scale)
    z = kumaraswamy_warp(a, *WARP) * scale
    assert 0.1 < np.mean(svm.decision(a) >= 0) < 0.9  # both classes: a decision worth comparing
    np.testing.assert_allclose(svm.decision(a), _decision_by_hand(svm, z), rtol=1e-10, atol=1e-10)
    unwarped = SVMParams(svm.support_vectors, svm.dual_coef, svm.intercept, svm.gamma, svm.scale)
    assert not np.allclose(unwarped.decision(a), svm.decision(a))  # the warp is used, not ignored
    with pytest.raises(ValueError, match="warp"):
        SVMParams(svm.support_vectors, svm.dual_coef, svm.intercept, svm.gamma, svm.scale, WARP[:, :5])
    with pytest.raises(ValueError, match="warp"):
        SVMParams(svm.support_vectors, svm.dual_coef, svm.intercept, svm.gamma, svm.scale, -WARP)


def _decision_by_hand(svm: SVMParams, z_scaled: np.ndarray) -> np.ndarray:
    sv = svm.support_vectors * svm.scale
    d2 = ((z_scaled[:, None, :] - sv[None, :, :]) ** 2).sum(-1)
    return np.exp(-svm.gamma * d2) @ svm.dual_coef + svm.intercept


def test_a_warped_svm_is_written_as_version_4_and_read_back_bit_for_bit(problem, quadrotor_model, tmp_path):
    for svm in (_svm(problem), SVMIntersection([_svm(problem), _svm(problem, np.ones((2, 6)), qoi=1)], ("p", "phi_dot")),
                SVMIntersection([_svm(problem, qoi=1), _svm(problem, qoi=2)], ("phi_dot", "theta_dot"))):
        model = _model(problem, quadrotor_model, svm)
        assert model.format_version == 4
        path = tmp_path / "warped.mgm"
        save_model(model, path)
        back = load_model(path)
        x = problem.box.to_unit(problem.box.uniform(500, np.random.default_rng(2)))
        np.testing.assert_array_equal(back.svm.decision(x), model.svm.decision(x))
        parts = back.svm.parts if isinstance(back.svm, SVMIntersection) else (back.svm,)
        assert any(p.warp is not None for p in parts)
    plain = _model(problem, quadrotor_model, SVMParams(*[getattr(_svm(problem), k) for k in
                                                         ("support_vectors", "dual_coef", "intercept", "gamma")]))
    assert plain.format_version == 2  # no warp, the file of before


@pytest.mark.parametrize("claimed", [2, 3])
def test_a_warped_svm_in_a_file_of_version_2_or_3_is_refused(problem, quadrotor_model, claimed):
    # a reader of versions 2 and 3 would evaluate the support vectors in the unit box: wrong everywhere
    svm = _svm(problem) if claimed == 2 else SVMIntersection([_svm(problem), _svm(problem, qoi=1)], ("p", "phi_dot"))
    header, arrays = _model(problem, quadrotor_model, svm).to_parts()
    with pytest.raises(ModelFileError, match="version 4"):
        model_from_bytes(encode(header, arrays, version=claimed))
    plain_header, plain_arrays = _model(problem, quadrotor_model, SVMParams(
        svm.support_vectors if claimed == 2 else svm.parts[0].support_vectors,
        svm.dual_coef if claimed == 2 else svm.parts[0].dual_coef, 0.1, 0.5)).to_parts()
    with pytest.raises(ModelFileError, match="version 4; but it holds one SVM"):
        model_from_bytes(encode(plain_header, plain_arrays, version=4))


def test_the_factored_kernel_decides_as_the_warped_model(problem, quadrotor_model):
    # the selector's three ways to a decision (numpy in the unit box, float64 per request, float32
    # for the search) against the model's own, on one SVM and on an intersection with a warped part
    box = problem.box
    controls = [3, 4, 5]
    rng = np.random.default_rng(3)
    a = box.uniform(200, rng)
    for svm in (_svm(problem, scale=np.array([0.3, 1.0, 0.3, 1.0, 0.5, 1.0])),
                SVMIntersection([_svm(problem), _svm(problem, np.ones((2, 6)), qoi=1), _svm(problem, qoi=2)],
                                ("p", "phi_dot", "theta_dot"))):
        model = _model(problem, quadrotor_model, svm)
        kernel = factored_kernel(model.svm, box, controls)
        unit = box.to_unit(a)
        truth = model.svm.decision(unit)
        states = kernel.state_unit(a[:, kernel.states])
        np.testing.assert_allclose(np.diag(kernel.decisions(unit[:, controls], states)), truth, rtol=1e-9, atol=1e-9)
        w = kernel.state_weights(states[:1])
        row = np.array([kernel.decisions64(a[i], w)[0] for i in range(len(a))])
        at_first_state = a.copy()
        at_first_state[:, kernel.states] = a[0, kernel.states]
        mine = model.svm.decision(box.to_unit(at_first_state))
        np.testing.assert_allclose(row, mine, rtol=1e-9, atol=1e-9)
        dec32 = kernel.search32(a, w.astype(np.float32))[:, 0] + kernel.intercept
        np.testing.assert_allclose(dec32, mine, atol=2e-4)
        assert np.mean(mine >= DEC_GUARD) not in (0.0, 1.0)  # both sides of the boundary among the rows


def test_the_trainer_fits_the_svm_in_the_warp_its_regression_learned():
    # bar10 at 150 random runs: the warped additive GP's sign, and SVMs fitted to it (a small
    # config: the test's time) in the unit box and in the GP's warp; the warped one follows it
    # (each disagrees with the regression's sign on 5.8 % and 1.5 % of the test set)
    p, x, q, eps = bar10_runs()
    g = qoi_gp(x, q, eps, seed=0, restarts=0, kernel=additive_kernel)
    warp = g.warp(0)
    assert warp is not None and warp.shape == (2, 10) and np.array_equal(warp, fitted_warp(g.gps[0].kernel_))
    assert qoi_gp(x, q, eps, seed=0, restarts=0, kernel=lambda d: additive_kernel(d, warp=False)).warp(0) is None
    f = lambda u: p.envelope.f_hat(g(u))
    test = p.box.to_unit(p.test_set)
    cfg = RegressionSVMConfig(pool=20_000, near=1500, uniform=500, validation=5000)
    off = {}
    for name, w in (("unit", None), ("warped", warp)):
        svc = fit_to_regression(f, 10, np.random.default_rng(4), cfg, warp=w)
        off[name] = float(np.mean((svc.decision_function(test) >= 0) != (f(test) >= 0)))
        np.testing.assert_allclose(svc.params().decision(test[:200]), svc.decision_function(test[:200]), atol=1e-8)
        assert (svc.params().warp is None) == (w is None) and ("warp" in svc.report()) == (w is not None)
    assert off["warped"] < 0.7 * off["unit"], off
