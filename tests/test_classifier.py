"""The shipped classifier fitted to a regression (training.classifier) and the per-dimension kernel
scale it needs in the model file and the selector."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.svm import SVC

from mavguard.model import EnvelopeModel, SVMParams, load_model, save_model
from mavguard.selector import Selector
from mavguard.svm_model import SVMIntersection
from training.classifier import (SPECIALIST_Z, IntersectionSVC, RegressionSVMConfig, ScaledSVC, cell_volumes, choose_source,
                                 fit_intersection, fit_to_regression, heldout_margin_error, margin_gp, positive_qois, qoi_gp,
                                 qoi_groups, sensitivity_scale)
from training.problems import get_problem

SCALE = np.array([0.05, 0.2, 0.05, 1.0, 0.97, 0.2])


def _scaled_model(rng):
    p = get_problem("quadrotor")
    x = rng.uniform(-1, 1, (300, 6))
    y = np.where(np.abs(x[:, 3]) + 0.3 * np.abs(x[:, 1]) < 0.6, 1, -1)
    svc = SVC(C=100.0, gamma=4.0).fit(x * SCALE, y)
    return p, svc, EnvelopeModel(p.box, p.envelope, SVMParams.from_sklearn(svc, SCALE), None)


def test_a_scaled_svm_decides_as_the_svc_fitted_on_scaled_inputs_and_survives_the_file(tmp_path):
    rng = np.random.default_rng(0)
    p, svc, model = _scaled_model(rng)
    xu = rng.uniform(-1, 1, (500, 6))
    np.testing.assert_allclose(model.svm.decision(xu), svc.decision_function(xu * SCALE), rtol=0, atol=1e-9)
    loaded = load_model(save_model(model, tmp_path / "scaled.mgm"))
    np.testing.assert_array_equal(loaded.svm.scale, model.svm.scale)
    np.testing.assert_array_equal(loaded.svm.decision(xu), model.svm.decision(xu))


def test_an_isotropic_svm_writes_no_scale_and_decides_as_before(tmp_path):
    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, (200, 2))
    svc = SVC(C=10.0, gamma=2.0).fit(x, np.where(x[:, 0] > 0.1, 1, -1))
    svm = SVMParams.from_sklearn(svc)
    header, _ = EnvelopeModel(get_problem("bar2").box, get_problem("bar2").envelope, svm, None).to_parts()
    assert svm.isotropic and "scale" not in header["svm"]
    np.testing.assert_allclose(svm.decision(x), svc.decision_function(x), rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="scale"):
        SVMParams(svm.support_vectors, svm.dual_coef, svm.intercept, svm.gamma, np.array([1.0, 0.0]))


def test_the_selector_factorizes_a_scaled_kernel():
    rng = np.random.default_rng(2)
    p, _, model = _scaled_model(rng)
    sel = Selector(model)
    a = p.box.uniform(50, rng)
    u = p.box.to_unit(a)
    want = model.svm.decision(u)
    np.testing.assert_allclose(np.diag(sel.decisions(u[:, 3:], u[:, :3])), want, rtol=0, atol=1e-9)
    np.testing.assert_allclose([sel.check(row).decision for row in a], want, rtol=0, atol=1e-9)
    dec32 = sel.kernel.search32(a, sel.kernel.state_weights(u[:1, :3]).astype(np.float32))[:, 0] + sel.kernel.intercept
    same_state = np.hstack([np.repeat(u[:1, :3], len(u), axis=0), u[:, 3:]])
    np.testing.assert_allclose(dec32, model.svm.decision(same_state), rtol=0, atol=1e-4)


def test_fit_to_regression_learns_which_inputs_matter_and_agrees_with_the_regression():
    # a known "regression": valid iff |x1| < 0.5 and x0 + x1 < 0.8; x2 does not matter
    def f(x):
        return np.minimum(0.5 - np.abs(x[:, 1]), 0.8 - x[:, 0] - x[:, 1])

    rng = np.random.default_rng(3)
    near = rng.uniform(-1, 1, (4000, 3))
    s = sensitivity_scale(f, near[np.abs(f(near)) < 0.1], 0.05)
    assert s[2] == 0.05 and s.max() == 1.0 and s[0] > 0.3
    cfg = RegressionSVMConfig(pool=20_000, near=1500, uniform=500, gammas=(2.0, 8.0), validation=2000)
    fitted = fit_to_regression(f, 3, np.random.default_rng(4), cfg)
    assert fitted.scale[2] == 0.05 and fitted.agreement > 0.97
    test = np.random.default_rng(5).uniform(-1, 1, (5000, 3))
    assert np.mean((fitted.decision_function(test) >= 0) == (f(test) >= 0)) > 0.97
    np.testing.assert_allclose(fitted.params().decision(test), fitted.decision_function(test), rtol=0, atol=1e-9)
    assert fit_to_regression(lambda x: np.ones(len(x)), 3, np.random.default_rng(6), cfg) is None  # one class: nothing to fit


def test_fit_to_regression_follows_a_regression_with_a_pole_without_flooring_the_other_input():
    # nonconvex's noise-free f_hat as the "regression": |tan(a2/2 + 2)| has a pole in the box, so
    # d f / d a2 is huge near it. An RMS scale still leaves a1 at 0.27-0.31 (seeds 4-6); were a1
    # floored at 0.05 (the failure seen on a GP fitted to greedy runs) this fit would need 338
    # support vectors instead of 126 for the same agreement (the daemon's decision time grows
    # with them)
    p = get_problem("nonconvex")

    def f(x):
        return p.envelope.f_hat(p.truth(p.box.from_unit(x)))

    cfg = RegressionSVMConfig(pool=20_000, near=1500, uniform=500, gammas=(8.0, 32.0), validation=2000)
    fitted = fit_to_regression(f, 2, np.random.default_rng(4), cfg)
    assert fitted.scale[1] == 1.0 and fitted.scale[0] > 0.2
    assert len(fitted.svc.support_vectors_) < 250
    test = np.random.default_rng(5).uniform(-1, 1, (20_000, 2))
    assert np.mean((fitted.decision_function(test) >= 0) == (f(test) >= 0)) > 0.997  # 0.9990 measured


def test_one_svm_per_qoi_draws_the_corners_where_the_quadrotors_limits_meet():
    # the noise-free margins as the "regression": six limits, a slab in each of p, phi_dot and
    # theta_dot. One SVM of f_hat rounds off where two slabs meet; one per QoI, and their minimum,
    # does not (seeds 4 and 6: one SVM 1.80 / 1.86 % of 20,000 inputs wrong with 382 / 367 support
    # vectors, the intersection 0.18 / 0.21 % with 266 / 247)
    p = get_problem("quadrotor")

    def margins(x):
        return p.envelope.margins(p.truth(p.box.from_unit(x)))

    # wide_points 1: the one SVM, whose widths do not follow the corners, gets no more points than the parts
    cfg = RegressionSVMConfig(pool=30_000, near=1500, uniform=500, gammas=(2.0, 8.0), validation=3000, wide_points=1.0)
    test = np.random.default_rng(5).uniform(-1, 1, (20_000, 6))
    truth = margins(test).min(axis=1) >= 0
    assert qoi_groups(p.envelope) == [("p", [0, 1]), ("phi_dot", [2, 3]), ("theta_dot", [4, 5])]
    one = fit_to_regression(lambda x: margins(x).min(axis=1), 6, np.random.default_rng(4), cfg)
    both = fit_intersection(margins, qoi_groups(p.envelope), 6, np.random.default_rng(4), cfg)
    assert isinstance(both, IntersectionSVC) and both.qois == ("p", "phi_dot", "theta_dot")
    wrong_one = np.mean((one.decision_function(test) >= 0) != truth)
    wrong_both = np.mean((both.decision_function(test) >= 0) != truth)
    assert wrong_both < 0.005 and wrong_both < wrong_one / 3
    assert both.agreement > 0.99
    # valid exactly where every part is, and so is what the model file carries
    parts = np.array([part.decision_function(test) for part in both.parts])
    np.testing.assert_array_equal(both.decision_function(test), parts.min(axis=0))
    shipped = both.params()
    assert isinstance(shipped, SVMIntersection) and shipped.qois == both.qois
    np.testing.assert_allclose(shipped.decision(test), both.decision_function(test), rtol=0, atol=1e-9)
    assert len(shipped.support_vectors) == sum(len(part.svc.support_) for part in both.parts)


def test_a_qoi_whose_limits_hold_everywhere_gives_no_part():
    # theta_dot's limits moved outside the box: every input meets them, so its SVM would have one
    # class; what is left is p and phi_dot, and with phi_dot's gone too the one SVM of p alone
    p = get_problem("quadrotor")

    def margins_with(wide):
        def margins(x):
            m = p.envelope.margins(p.truth(p.box.from_unit(x)))
            m[:, wide] = 1.0
            return m
        return margins

    cfg = RegressionSVMConfig(pool=10_000, near=600, uniform=300, gammas=(8.0,), validation=1000)
    groups = qoi_groups(p.envelope)
    two = fit_intersection(margins_with([4, 5]), groups, 6, np.random.default_rng(7), cfg)
    assert isinstance(two, IntersectionSVC) and two.qois == ("p", "phi_dot")
    # the parts fitted two at a time are the same parts, in the same order, the missing one missing too
    threaded = fit_intersection(margins_with([4, 5]), groups, 6, np.random.default_rng(7), cfg, threads=2)
    assert threaded.qois == two.qois
    for a, b in zip(threaded.parts, two.parts):
        np.testing.assert_array_equal(a.svc.support_vectors_, b.svc.support_vectors_)
        np.testing.assert_array_equal(a.svc.dual_coef_, b.svc.dual_coef_)
    alone = fit_intersection(margins_with([2, 3, 4, 5]), groups, 6, np.random.default_rng(7), cfg)
    assert isinstance(alone, ScaledSVC)
    everywhere = fit_intersection(lambda x: np.ones((len(x), 6)), groups, 6, np.random.default_rng(7), cfg)
    assert everywhere is None  # one class: nothing to fit


def test_qoi_gp_follows_a_wiggly_qoi_from_noisy_runs_given_their_noise():
    # multimodal's QoI on its unit box: sin(5 a1 / 2) has about 4 periods across a1
    p = get_problem("multimodal")
    rng = np.random.default_rng(7)
    x = rng.uniform(-1, 1, (150, 2))
    eps = np.where(rng.uniform(size=150) < 0.5, 0.05, 0.25)  # two tolerances: the loose runs count for less
    q = np.asarray(p.run(p.box.from_unit(x), eps, rng).qois, float)
    g = qoi_gp(x, q, eps, seed=0)
    test = rng.uniform(-1, 1, (4000, 2))
    truth = p.truth(p.box.from_unit(test))
    assert g(test).shape == truth.shape
    rms = float(np.sqrt(np.mean((g(test) - truth) ** 2)))
    assert rms < 0.1 * float(truth.std())
    np.testing.assert_array_equal(qoi_gp(x, q, eps, seed=0)(test), g(test))  # seeded: the same fit again
    q_nan = q.copy()
    q_nan[:3] = np.nan  # runs without a value are left out, not regressed
    assert np.all(np.isfinite(qoi_gp(x, q_nan, eps, seed=0)(test)))


@pytest.mark.parametrize("seed", range(4))
def test_a_positive_qoi_regressed_in_log_is_nearer_the_truth_than_regressed_as_it_is(seed):
    # bar2's u = l1/E1 + l2/E2 > 0, steep near small E; a run's noise eps |u| is the same eps in log u
    p = get_problem("bar2")
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (60, 2))
    eps = np.where(rng.uniform(size=60) < 0.5, 0.05, 0.25)
    q = np.asarray(p.run(p.box.from_unit(x), eps, rng).qois, float)
    test = rng.uniform(-1, 1, (4000, 2))
    truth = p.truth(p.box.from_unit(test)).reshape(len(test), -1)
    assert positive_qois(q).tolist() == [True]

    def rel_rms(log):
        return float(np.sqrt(np.mean(((qoi_gp(x, q, eps, seed=0, log=log)(test) - truth) / truth) ** 2)))

    plain, in_log = rel_rms(None), rel_rms(positive_qois(q))
    print(f"bar2, 60 runs, seed {seed}: relative rms error {plain:.4f} as it is, {in_log:.4f} in log")
    assert in_log < 0.85 * plain  # measured 0.59-0.79 over these four seeds
    with pytest.raises(ValueError, match="non-positive"):
        qoi_gp(x, -q, eps, seed=0, log=[True])
    assert positive_qois(np.array([[1.0, -1.0], [np.nan, 2.0], [3.0, 4.0]])).tolist() == [True, False]


def test_the_heldout_margin_error_ranks_predictors_as_the_truth_does_despite_the_label_noise():
    rng = np.random.default_rng(8)
    truth = rng.uniform(-2, 2, 3000)
    observed = truth + rng.normal(0, 0.3, truth.size)  # noise far above either predictor's error
    near = truth + rng.normal(0, 0.05, truth.size)
    far = truth + rng.normal(0, 0.15, truth.size)
    assert heldout_margin_error(near, observed) < heldout_margin_error(far, observed)
    # beyond the clip the size of the error does not count: the sign is settled there
    assert heldout_margin_error(np.array([5.0, -7.0]), np.array([50.0, -2.0])) == 0.0
    assert heldout_margin_error(np.array([np.nan]), np.array([-3.0])) == 0.0  # NaN: not valid, as far as the clip
    assert heldout_margin_error(np.array([0.5]), np.array([0.0]), clip=0.2) == pytest.approx(0.04)


def test_regression_sources_are_checked():
    with pytest.raises(ValueError, match="sources"):
        RegressionSVMConfig(sources=("critic", "kriging"))
    assert RegressionSVMConfig(sources=("gp_margin",)).sources == ("gp_margin",)


def _boundary_runs(rng, n_near=200, n_far=12):
    """Runs as the samplers leave them: most in a band about the boundary ``x0 = 0.5`` of a 2-D
    box (truth ``f = 0.5 - x0``), a few spread over it (an initial random design)."""
    near = np.column_stack([rng.uniform(0.4, 0.6, n_near), rng.uniform(-1, 1, n_near)])
    return np.vstack([near, rng.uniform(-1, 1, (n_far, 2))])


def test_a_regression_wrong_far_from_the_runs_loses_to_the_label_svm_once_runs_weigh_their_share_of_the_box():
    rng = np.random.default_rng(0)
    x = _boundary_runs(rng)
    truth = lambda v: 0.5 - v[:, 0]
    reg = lambda v: np.where(v[:, 0] < -0.2, -1.0, truth(v))  # exact at the boundary, "invalid" on 40 % of the box
    svm = lambda v: (truth(v) >= 0) ^ (np.abs(truth(v)) < 0.03)  # right far away, wrong in a band about the boundary
    grid = np.random.default_rng(1).uniform(-1, 1, (20_000, 2))
    assert np.mean((reg(grid) >= 0) != (truth(grid) >= 0)) > 0.35 > 0.05 > np.mean(svm(grid) != (truth(grid) >= 0))
    f_obs, w = truth(x), np.ones(len(x))
    # the rule before: every run counts alike, and the band's runs outvote the few far ones
    old, _ = choose_source({"gp": reg(x)}, svm(x), f_obs, w, np.ones(len(x)))
    assert old == "gp"
    new, report = choose_source({"gp": reg(x)}, svm(x), f_obs, w, cell_volumes(x, np.random.default_rng(2)))
    assert new is None and report["heldout_svm"] > report["heldout_regression"]
    # a regression right everywhere still beats the label SVM's band of errors
    good, report = choose_source({"gp": truth(x)}, svm(x), f_obs, w, cell_volumes(x, np.random.default_rng(2)))
    assert good == "gp" and report["heldout_regression"] > report["heldout_svm"]


@pytest.mark.parametrize("specialist", ["gp_margin", "critic", "gp_additive"])
def test_a_specialist_replaces_gp_only_when_clearly_better_held_out(specialist):
    rng = np.random.default_rng(5)
    x = _boundary_runs(rng)
    f_obs = 0.5 - x[:, 0] + rng.normal(0.0, 0.02, len(x))  # observed with each run's noise
    gp = 0.5 - x[:, 0] + rng.normal(0.0, 0.03, len(x))
    # gp's errors give or take a little noise: nominally the better of the two, not clearly (z 0.8)
    near_tie = gp + np.random.default_rng(109).normal(0.0, 0.01, len(x))
    t = 0.5 - x[:, 0]
    vol, w, svm = cell_volumes(x, np.random.default_rng(2)), np.ones(len(x)), (t >= 0) ^ (np.abs(t) < 0.05)  # a poor label SVM
    assert heldout_margin_error(near_tie, f_obs) < heldout_margin_error(gp, f_obs)  # the smaller mean alone would take it
    best, report = choose_source({specialist: near_tie, "gp": gp}, svm, f_obs, w, vol)  # the sources' order
    assert best == "gp" and 0.0 < report["specialist_z"][specialist] < SPECIALIST_Z
    better = 0.5 - x[:, 0] + rng.normal(0.0, 0.005, len(x))  # far nearer the observations, run by run
    best, report = choose_source({specialist: better, "gp": gp}, svm, f_obs, w, vol)
    assert best == specialist and report["specialist_z"][specialist] > SPECIALIST_Z
    alone, _ = choose_source({specialist: better}, svm, f_obs, w, vol)  # the only source configured
    assert alone == specialist


def test_cell_volumes_are_each_runs_share_of_the_box():
    x = np.array([[-0.5, 0.0], [0.5, 0.0]])
    v = cell_volumes(x, np.random.default_rng(3), n=40_000)
    assert v.sum() == pytest.approx(1.0) and v == pytest.approx([0.5, 0.5], abs=0.01)
    x = np.array([[-0.5, 0.0], [0.4, 0.0], [0.6, 0.0]])  # cells split at x0 = -0.05 and 0.5
    v = cell_volumes(x, np.random.default_rng(3), n=40_000)
    assert v == pytest.approx([0.475, 0.275, 0.25], abs=0.01)


def test_margin_gp_is_not_thrown_by_a_pole_that_ruins_the_qoi_gp():
    # nonconvex: runs bunched on the boundary, a few uniform, four beside the pole of tan(a2/2 + 2)
    # (QoI values to -200 there, against ~3 at the limit), as a greedy sampler leaves them
    p = get_problem("nonconvex")
    pole = (2 * (1.5 * np.pi - 2.0) - 5.0) / 5.0  # a2 = 2 (3 pi / 2 - 2), on the unit box
    rng = np.random.default_rng(0)
    cand = rng.uniform(-1, 1, (4000, 2))
    near = cand[np.argsort(np.abs(p.true_margin(p.box.from_unit(cand))))[:130]]
    by_pole = np.column_stack([rng.uniform(-1, 1, 4), pole + rng.uniform(-0.01, 0.01, 4)])
    x = np.vstack([near, rng.uniform(-1, 1, (16, 2)), by_pole])
    eps = np.full(len(x), 0.05)
    q = np.asarray(p.run(p.box.from_unit(x), eps, rng).qois, float)
    test = rng.uniform(-1, 1, (5000, 2))
    truth = p.true_valid(p.box.from_unit(test))
    gp_wrong = np.mean((p.envelope.f_hat(qoi_gp(x, q, eps, seed=0)(test)) >= 0) != truth)
    f = margin_gp(x, q, eps, p.envelope, seed=0)
    margin_wrong = np.mean((f(test) >= 0) != truth)
    assert gp_wrong > 0.2 and margin_wrong < 0.03  # 0.373 and 0.012 measured
    np.testing.assert_array_equal(margin_gp(x, q, eps, p.envelope, seed=0)(test), f(test))  # seeded
    # near the boundary the estimate is the margin itself, not its tanh
    fx = f(near)
    m = p.true_margin(p.box.from_unit(near))
    assert np.median(np.abs(fx - m)) < 0.05 and np.all(np.isfinite(fx))


def test_wider_kernels_are_tried_only_where_the_usual_widths_do_not_follow_the_regression():
    small = dict(pool=10_000, near=600, uniform=300, gammas=(8.0,), wide_gammas=(0.1,), validation=1000)
    flat = lambda x: x.mean(axis=1)  # a flat boundary across ten inputs: points lie far apart for gamma 8
    never = fit_to_regression(flat, 10, np.random.default_rng(4), RegressionSVMConfig(**small, wide_below=0.0))
    wide = fit_to_regression(flat, 10, np.random.default_rng(4), RegressionSVMConfig(**small))
    assert never.svc.gamma == 8.0 and never.agreement < 0.99
    assert wide.svc.gamma == 0.1 and wide.agreement > never.agreement
    slab = lambda x: 0.5 - np.abs(x[:, 0])  # two inputs, the usual width follows it: the wide one is not fitted
    unfit = {**small, "wide_gammas": (-1.0,)}  # scikit-learn refuses a negative gamma, so fitting it would raise
    usual = fit_to_regression(slab, 2, np.random.default_rng(4), RegressionSVMConfig(**unfit))
    assert usual.svc.gamma == 8.0 and usual.agreement >= 0.99
    with pytest.raises(ValueError, match="gamma"):
        fit_to_regression(flat, 10, np.random.default_rng(4), RegressionSVMConfig(**unfit))


def test_the_wider_kernels_are_fitted_to_more_points_and_follow_the_regression_better_for_them():
    """Where the usual widths fail to follow the regression, the wider ones get ``wide_points``
    times the ``near`` and ``uniform`` points; the usual ones keep ``near`` + ``uniform``."""
    small = dict(pool=10_000, near=600, uniform=300, gammas=(8.0,), wide_gammas=(0.1,), validation=2000)
    flat = lambda x: x.mean(axis=1)  # noqa: E731  (ten inputs: gamma 8 does not follow it)
    pool = np.random.default_rng(4).uniform(-1.0, 1.0, size=(10_000, 10))  # fit_to_regression's pool
    n_near = int(np.sum(np.abs(flat(pool)) < RegressionSVMConfig().band))
    assert n_near > 2400  # enough for every count below
    fewer = fit_to_regression(flat, 10, np.random.default_rng(4), RegressionSVMConfig(**small, wide_points=1.0))
    more = fit_to_regression(flat, 10, np.random.default_rng(4), RegressionSVMConfig(**small, wide_points=4.0))
    usual = fit_to_regression(flat, 10, np.random.default_rng(4),
                              RegressionSVMConfig(**small, wide_below=0.0, wide_points=4.0))
    assert fewer.svc.gamma == more.svc.gamma == 0.1 and usual.svc.gamma == 8.0
    assert fewer.svc.shape_fit_[0] == 600 + 300 and more.svc.shape_fit_[0] == 2400 + 1200
    assert usual.svc.shape_fit_[0] == 600 + 300  # the usual widths never see the wider ones' points
    assert more.agreement > fewer.agreement
