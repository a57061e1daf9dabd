"""The outer loop (training/algorithm1.py), the fit around it (training/trainer.py) and the
evaluation (training/evaluate.py): seeded reproducibility, a pinned seeded fit, the SAC actor's
concentration near the boundary, error statistics, Table 1 and misclassification, and
predict/decision_function consistency (scikit-learn style)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mavguard.model import EnvelopeModel
from training.algorithm1 import REWARD_FLOOR, reward_of, run
from training.evaluate import misclassification, table1
from training.problems import get_problem
from training.samplers import make_sampler
from training.svm import ConstantClassifier, svm_params
from training.trainer import TrainConfig, error_stats, fit, saturated_qois

BUDGET = 40
CONFIG = TrainConfig(budget_runs=BUDGET, pool_size=5000, check_size=500, critic_steps=300)


@pytest.fixture(scope="module")
def bar2():
    return get_problem("bar2")


@pytest.fixture(scope="module")
def fits(bar2):
    """Two fits with the same arguments (seed 0) and one with seed 1, per sampler; cached."""
    cache = {}

    def get(sampler: str, seed: int, copy: int = 0):
        key = (sampler, seed, copy)
        if key not in cache:
            s = make_sampler(sampler)
            cache[key] = (fit(bar2, s, CONFIG, seed=seed), s)
        return cache[key]

    return get


# --- same seed, same file ----------------------------------------------------------------------


@pytest.mark.parametrize("sampler", ["sac", "greedy"])
def test_same_seed_gives_a_bit_identical_svm(fits, sampler):
    (a, _), (b, _) = fits(sampler, 0, 0), fits(sampler, 0, 1)
    np.testing.assert_array_equal(np.asarray(a.history.x_unit), np.asarray(b.history.x_unit))
    np.testing.assert_array_equal(a.history.eps, b.history.eps)
    ca, cb = a.classifier, b.classifier
    np.testing.assert_array_equal(ca.support_vectors_, cb.support_vectors_)
    np.testing.assert_array_equal(ca.dual_coef_, cb.dual_coef_)
    np.testing.assert_array_equal(ca.intercept_, cb.intercept_)
    ma, mb = a.model, b.model
    np.testing.assert_array_equal(ma.svm.support_vectors, mb.svm.support_vectors)
    np.testing.assert_array_equal(ma.svm.dual_coef, mb.svm.dual_coef)
    assert ma.svm.intercept == mb.svm.intercept and ma.svm.gamma == mb.svm.gamma
    for la, lb in zip(ma.critic.critics, mb.critic.critics):
        for (wa, ba), (wb, bb) in zip(la, lb):
            np.testing.assert_array_equal(wa, wb)
            np.testing.assert_array_equal(ba, bb)
    assert ma.error_stats == mb.error_stats and a.cost == b.cost


@pytest.mark.parametrize("sampler", ["sac", "greedy"])
def test_a_different_seed_gives_a_different_svm(fits, sampler):
    (a, _), (c, _) = fits(sampler, 0, 0), fits(sampler, 1)
    sa, sc = a.classifier.support_vectors_, c.classifier.support_vectors_
    assert sa.shape != sc.shape or not np.array_equal(sa, sc)
    assert not np.array_equal(np.asarray(a.history.x_unit), np.asarray(c.history.x_unit))


def test_fit_spends_exactly_the_run_budget_and_reports_its_cost(fits):
    res, _ = fits("sac", 0)
    assert res.runs == BUDGET == len(res.history.x_unit) == res.model.meta["runs"]
    assert res.cost == pytest.approx(float(np.sum(res.history.cost)), rel=1e-12)
    assert res.model.meta["cost"] == res.cost and res.model.meta["seed"] == 0
    assert res.model.meta["problem"] == "bar2" and res.model.meta["sampler"] == "sac"


# --- the actor concentrates near the boundary ---------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name, budget", [("bar2", 100), ("quadrotor", 300)])
def test_sac_last_runs_lie_nearer_the_boundary_than_random_runs(name, budget):
    problem = get_problem(name)
    config = TrainConfig(budget_runs=budget)
    median = {}
    for sampler in ("random", "sac"):
        # the loop alone: its runs are what is judged; `fit` (the same loop, then the shipped critic, the
        # cross-validation and the regression sources) would add minutes of fits nothing here reads
        res = run(problem, make_sampler(sampler), config, seed=0)
        x = np.asarray(res.history.x_unit)
        margin = np.abs(problem.true_margin(problem.box.from_unit(x)))  # noise-free |f_hat|
        median[sampler] = float(np.median(margin[-50:]))
    assert median["sac"] < 0.5 * median["random"], (
        f"{name}: median |f_hat| of the last 50 runs: sac {median['sac']:.4f}, random {median['random']:.4f} "
        f"(ratio {median['sac'] / median['random']:.2f}, needs < 0.5)")


# --- what the regressions see ------------------------------------------------------------------


@pytest.mark.parametrize("name", ["nonconvex", "disjoint4", "quadrotor"])
def test_saturated_qois_keep_every_label_and_floored_reward_and_clip_only_beyond_the_floor(name):
    problem = get_problem(name)
    a = problem.box.uniform(20_000, np.random.default_rng(3))
    q = problem.run(a, np.full(len(a), 0.1), np.random.default_rng(4)).qois
    s = saturated_qois(q, problem.envelope)
    env = problem.envelope
    assert np.array_equal(env.valid(s), env.valid(q))
    assert np.array_equal(reward_of(env.f_hat(s)), reward_of(env.f_hat(q)))
    moved = s != q
    on = np.array([[lim.qoi == qoi for qoi in env.qois] for lim in env.limits])  # (limit, QoI)
    for j in range(len(env.qois)):  # a QoI moves only where every limit on it is beyond the floor
        assert np.all(np.abs(env.margins(q)[moved[:, j]][:, on[:, j]]) >= -REWARD_FLOOR)
    if name == "quadrotor":  # its QoIs never leave the floor's reach: nothing moves
        assert not moved.any()
    else:  # the tan poles and the product's corners: some runs move, onto the floor's reach exactly
        assert moved.any(axis=1).mean() > 0.01
        assert np.allclose(np.abs(env.margins(s)[moved[:, 0]]), -REWARD_FLOOR)


def test_a_qoi_critic_whose_first_fit_stalls_is_refitted_to_one_that_follows_the_runs():
    # the 200 runs of the third held-out fold of `mavguard-train fit --problem disjoint4 --seed 0`:
    # at the critic's L2 penalty L-BFGS stops at the near-constant fit from every initialization
    from pathlib import Path

    from sklearn.neural_network import MLPRegressor

    from training.trainer import QOI_ACTIVATION, QOI_ALPHA, QOI_HIDDEN, qoi_critic

    runs = np.load(Path(__file__).parent / "data" / "runs" / "disjoint4-akmcs_cover-seed0-fold3.npz")
    x, q = runs["x_unit"], saturated_qois(runs["qois"], get_problem("disjoint4").envelope)
    target = ((q - q.mean(axis=0)) / q.std(axis=0))[:, 0]
    for init in (3, 4):  # the stall this test is about
        one = MLPRegressor(hidden_layer_sizes=QOI_HIDDEN, activation=QOI_ACTIVATION, solver="lbfgs", alpha=QOI_ALPHA,
                           max_iter=2000, tol=1e-7, random_state=init).fit(x, target)
        assert 1.0 - np.mean((one.predict(x) - target) ** 2) < 0.05
    critic = qoi_critic(x, q, get_problem("disjoint4").envelope, seed=3)
    r2 = 1.0 - np.mean((critic.qois(x)[:, 0] - q[:, 0]) ** 2) / np.var(q[:, 0])
    assert r2 > 0.8, f"the shipped critic explains {r2:.3f} of its runs' variance"


# --- error statistics (eq. 16-17) ---------------------------------------------------------------


def test_error_stats_on_hand_made_arrays():
    r = np.array([-0.10, -0.20, -0.30, -0.40, -0.50])
    rbar = np.array([-0.10, -0.40, 0.00, np.nan, -0.40])
    eps = np.array([0.05, 0.10, 0.20, 0.05, 0.025])
    s = error_stats(r, rbar, eps)
    err = np.array([0.0, 0.2, 0.3, 0.1])  # the NaN estimate is left out
    w = np.array([0.0, 2.0, 1.5, 4.0])    # err / eps
    assert s["n"] == 4
    assert s["mean_err"] == pytest.approx(0.15, rel=1e-12)
    assert s["sigma_err"] == pytest.approx(np.sqrt(np.mean((err - 0.15) ** 2)), rel=1e-12)
    assert s["sigma_err"] == pytest.approx(0.1118033988749895, rel=1e-12)
    assert s["r_err_max"] == pytest.approx(0.3, rel=1e-12)
    assert s["mean_weighted_err"] == pytest.approx(1.875, rel=1e-12)
    assert s["sigma_weighted_err"] == pytest.approx(np.std(w), rel=1e-12)
    assert 0.2 <= s["q95_err"] <= 0.3


def test_error_stats_of_a_perfect_critic_and_of_no_data():
    r = np.array([-0.1, -0.3])
    s = error_stats(r, r.copy(), np.array([0.05, 0.05]))
    assert s["mean_err"] == s["sigma_err"] == s["r_err_max"] == s["mean_weighted_err"] == 0.0
    assert error_stats(r, np.full(2, np.nan), np.array([0.05, 0.05])) == {"n": 0}


def test_model_in_sample_error_stats_are_those_of_its_critic_on_the_training_runs(bar2):
    sampler = make_sampler("sac")
    res = fit(bar2, sampler, replace(CONFIG, shipped_critic="reward"), seed=0)  # the paper's: the SAC's own critic
    hist = res.history
    x, _, eps, _ = hist.arrays()
    np.testing.assert_array_equal(sampler.sac.x_unit_, x)
    r = sampler.sac.rewards_  # eq. 11 as the critic was trained on it
    assert np.all(r <= 0)
    expected = error_stats(r, sampler.sac.predict_reward(x), eps)
    got = res.model.error_stats["in_sample"]
    for key in ("n", "mean_err", "sigma_err", "r_err_max", "mean_weighted_err"):
        assert got[key] == pytest.approx(expected[key], rel=1e-12, abs=1e-15), key
    before = error_stats(r, np.asarray(hist.rbar_before, float), eps)
    assert res.model.error_stats["before_run"] == pytest.approx(before, rel=1e-12)


# --- misclassification and Table 1 --------------------------------------------------------------


def _constant_model(problem, label: int) -> EnvelopeModel:
    params = svm_params(ConstantClassifier(label), np.zeros((1, problem.dim)), np.ones(1, bool))
    return EnvelopeModel(problem.box, problem.envelope, params, None)


def test_misclassification_of_constant_models_is_the_share_of_the_other_class(bar2):
    valid_share = float(np.mean(bar2.test_labels))
    assert 0.1 < valid_share < 0.9
    assert misclassification(_constant_model(bar2, 1), bar2) == pytest.approx(1.0 - valid_share, abs=1e-12)
    assert misclassification(_constant_model(bar2, -1), bar2) == pytest.approx(valid_share, abs=1e-12)


def test_misclassification_of_a_fit_matches_its_sklearn_classifier(bar2, fits):
    res, _ = fits("greedy", 0)
    pred = res.classifier.predict(bar2.box.to_unit(bar2.test_set)) == 1
    expected = float(np.mean(pred != bar2.test_labels))
    mis = misclassification(res.model, bar2)
    assert 0.0 <= mis <= 1.0
    assert mis == pytest.approx(expected, abs=1e-4)  # at most one tie at s = 0 may differ


def test_table1_rates_are_shares_and_targets_are_more_often_truly_valid(bar2, fits):
    res, _ = fits("sac", 0)
    t = table1(res.model, bar2)
    assert t["n"] == 1000 and 0 <= t["no_target"] < t["n"]
    for key in ("candidates", "targets", "candidates_truly_valid", "targets_truly_valid"):
        assert 0.0 <= t[key] <= 1.0, (key, t[key])
    assert t["targets_truly_valid"] > t["candidates_truly_valid"], t
    # the candidates are uniform, like the test set: their rate is near the test-set rate
    assert abs(t["candidates"] - misclassification(res.model, bar2)) < 0.05, t
    assert table1(res.model, bar2) == t  # seeded


# --- scikit-learn style consistency -------------------------------------------------------------


@pytest.mark.parametrize("sampler", ["sac", "greedy"])
def test_predict_agrees_with_the_sign_of_decision_function(bar2, fits, sampler):
    res, _ = fits(sampler, 0)
    a = bar2.test_set
    s = res.model.decision_function(a)
    np.testing.assert_array_equal(res.model.predict_valid(a), s >= 0)
    assert np.any(s > 0) and np.any(s < 0)
    xu = bar2.box.to_unit(a)
    s_svc = res.classifier.decision_function(xu)
    np.testing.assert_array_equal(res.classifier.predict(xu), np.where(s_svc > 0, 1, -1))
    np.testing.assert_allclose(s, s_svc, rtol=0, atol=1e-9)
    clear = np.abs(s_svc) > 1e-9
    np.testing.assert_array_equal(res.model.predict_valid(a)[clear], res.classifier.predict(xu)[clear] == 1)


def test_fit_stops_once_the_check_set_stops_changing_class():
    problem = get_problem("bar2")
    config = TrainConfig(budget_runs=2000, converge_tol=0.01, converge_patience=3)
    res = run(problem, make_sampler("greedy"), config, seed=0)  # the loop `fit` runs first: it decides when to stop
    changed = [c for _, _, c in res.history.refits]
    assert res.runs < 2000
    assert all(c <= 0.01 for c in changed[-3:]) and not all(c <= 0.01 for c in changed[-4:])


@pytest.mark.parametrize("critic", ["reward", "qoi"])
def test_the_shipped_error_statistics_are_held_out(critic):
    problem = get_problem("bar2")
    cfg = TrainConfig(budget_runs=40, critic_steps=300, shipped_critic=critic)
    held = fit(problem, make_sampler("random"), replace(cfg, critic_folds=4), seed=2).model
    own = fit(problem, make_sampler("random"), replace(cfg, critic_folds=0), seed=2).model
    assert held.critic.output == critic
    assert held.error_stats["source"] == "4-fold" and own.error_stats["source"] == "in_sample"
    assert own.error_stats["mean_err"] == own.error_stats["in_sample"]["mean_err"]
    # a critic judged on runs it never saw is further off than on the runs it was fitted to (the
    # reward critic all but interpolates its runs; the QoI critic's L2 penalty keeps it from that)
    factor = 2.0 if critic == "reward" else 1.0
    assert held.error_stats["mean_err"] > factor * held.error_stats["in_sample"]["mean_err"]
    assert held.error_stats["in_sample"] == own.error_stats["in_sample"]  # the shipped critic is the same


def test_the_qoi_critic_learns_the_quadrotor_reward_from_300_noisy_runs():
    from training.trainer import qoi_critic, reward_of

    problem = get_problem("quadrotor")
    rng = np.random.default_rng(0)
    a = problem.box.uniform(300, rng)
    q = problem.simulator.run(a, 0.05, rng).qois
    critic = qoi_critic(problem.box.to_unit(a), q, problem.envelope, seed=0)
    test = problem.box.uniform(3000, np.random.default_rng(1))
    err = np.abs(critic.reward(problem.box.to_unit(test)) - reward_of(problem.envelope.f_hat(problem.truth(test))))
    print(f"QoI critic, 300 noisy uniform runs: held-out reward error mean {err.mean():.4f}, q95 {np.quantile(err, 0.95):.4f}")
    # the reward critic's recipe on the same kind of data is ~0.16 off (README, "A model")
    assert err.mean() < 0.05


# --- a pinned seeded fit ------------------------------------------------------------------------


def test_a_30_run_bar2_sac_fit_reproduces_its_recorded_result(bar2):
    """Recorded on the code before the training package was restructured (loop, samplers, problem
    modules): any later restructuring must give the same runs, cost and classifier. The recorded
    classifier is the loop's label SVM (``classifier="paper"``).

    To the digits a CPU keeps: on an AMD EPYC torch's float kernels move the runs' tolerances in
    their 13th digit (cost 72.14168228292989, eps sum 3.507213451117932), and libsvm, which stops
    once its optimality gap is below 1e-3, turns that into another stopping point: intercept
    -0.5044210347654301 (3.6e-4 off), |dual| sum 47.77899750603883 (9e-5 off), the critic's
    mean error 0.3679008292715551 (1.5e-5 off), the same 14 support vectors and test labels. A
    changed random stream or rule moves each of these by far more (seed 1: cost 8.73)."""
    res = fit(bar2, make_sampler("sac"), TrainConfig(budget_runs=30, classifier="paper"), seed=0)
    m = res.model
    assert res.runs == 30 and len(m.svm.support_vectors) == 14
    assert res.cost == pytest.approx(72.14168228283674, rel=1e-10)
    assert misclassification(m, bar2) == 0.0612
    assert float(np.sum(res.history.eps)) == pytest.approx(3.5072134511178805, rel=1e-10)
    assert float(m.svm.intercept) == pytest.approx(-0.5046043967726044, rel=1e-3)
    assert float(np.abs(m.svm.dual_coef).sum()) == pytest.approx(47.78329815700282, rel=1e-3)
    assert m.error_stats["mean_err"] == pytest.approx(0.3679064734946204, rel=1e-4)


# --- which regression the shipped SVM is fitted to ----------------------------------------------


def test_the_shipped_svm_follows_the_regression_that_is_better_held_out():
    """multimodal's ``sin(5 a1 / 2)`` is smoothed away by the MLP critic's one L2 penalty; the
    Gaussian process fits its length scales to the runs. Judged on the held-out runs, the GP is
    chosen, and the SVM fitted to it beats what the critic-only rule ships from the same runs."""
    p = get_problem("multimodal")
    from training.classifier import RegressionSVMConfig

    small = RegressionSVMConfig(pool=20_000, near=1500, uniform=500, gammas=(8.0, 32.0), validation=2000)
    cfg = replace(CONFIG, budget_runs=120, regression_svm=small)
    both = fit(p, make_sampler("random"), cfg, seed=3)
    critic_only = fit(p, make_sampler("random"), replace(cfg, regression_svm=replace(small, sources=("critic",))), seed=3)
    np.testing.assert_array_equal(np.asarray(both.history.x_unit), np.asarray(critic_only.history.x_unit))  # the same runs
    rep, old = both.model.meta["classifier"], critic_only.model.meta["classifier"]
    errors = rep["heldout_margin_error"]
    assert set(errors) == {"critic", "gp", "gp_margin", "gp_additive"} and set(old["heldout_margin_error"]) == {"critic"}
    assert errors["gp"] < min(errors["critic"], errors["gp_margin"], errors["gp_additive"])  # a product: not a sum of curves
    assert rep["kind"] == "regression" and rep["source"] == "gp"
    assert misclassification(both.model, p) < misclassification(critic_only.model, p)


# --- one SVM per QoI --------------------------------------------------------------------------


@pytest.mark.slow
def test_a_quadrotor_fit_ships_one_svm_per_qoi_and_its_file_and_evaluate_say_so(tmp_path):
    import subprocess
    import sys

    from mavguard.model import SVMIntersection, load_model, save_model
    from training.bench import small_config

    problem = get_problem("quadrotor")
    res = fit(problem, make_sampler("random"), TrainConfig(budget_runs=120, **small_config()), seed=0)
    svm, report = res.model.svm, res.model.meta["classifier"]
    assert report["kind"] == "regression", report
    assert isinstance(svm, SVMIntersection) and svm.qois == ("p", "phi_dot", "theta_dot")
    assert [part["qoi"] for part in report["parts"]] == list(svm.qois)
    assert sum(part["support_vectors"] for part in report["parts"]) == len(svm.support_vectors)
    x = problem.box.uniform(2000, np.random.default_rng(3))
    np.testing.assert_array_equal(res.model.predict_valid(x), np.all([
        p.decision(problem.box.to_unit(x)) >= 0 for p in svm.parts], axis=0))  # valid where every part is
    path = save_model(res.model, tmp_path / "quadrotor.mgm")
    np.testing.assert_array_equal(load_model(path).decision_function(x), res.model.decision_function(x))
    out = subprocess.run([sys.executable, "-m", "training.cli", "evaluate", str(path)], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert "one SVM per QoI" in out.stdout and "p " in out.stdout and "theta_dot " in out.stdout


def test_the_critic_iteration_cap_reaches_the_shipped_critics_fit_and_a_cap_below_one_is_refused():
    """``critic_iters`` caps the QoI critic's L-BFGS (``bench --small`` sets 200): one iteration from
    the same start leaves other weights than the default's fit, and the same runs."""
    bar2 = get_problem("bar2")
    base = TrainConfig(budget_runs=20, pool_size=2000, check_size=200, sign_gate=False, classifier="paper")
    full, capped = (fit(bar2, make_sampler("random"), replace(base, critic_iters=it), seed=0) for it in (2000, 1))
    assert np.array_equal(full.history.x_unit, capped.history.x_unit)
    (w_full, _), (w_capped, _) = full.model.critic.critics[0][0], capped.model.critic.critics[0][0]
    assert w_full.shape == w_capped.shape and not np.allclose(w_full, w_capped)
    with pytest.raises(ValueError, match="critic_iters must be at least 1"):
        TrainConfig(critic_iters=0)


def test_the_fits_after_the_runs_report_their_progress_up_to_the_last(bar2):
    calls = []
    fit(bar2, make_sampler("random"), replace(CONFIG, budget_runs=30), seed=0, threads=2,
        fitting=lambda done, total: calls.append((done, total)))
    totals = {t for _, t in calls}
    assert len(totals) == 1  # one total throughout
    (total,) = totals
    done = [d for d, _ in calls]
    # the start, each of the K-fold models, the runs' GP and the critic as it finishes, then the shipped SVM
    assert done == list(range(total + 1)) and total > 2 * CONFIG.critic_folds


def test_in_threads_returns_results_in_the_tasks_order_and_raises_a_tasks_error():
    import threading

    from training.executors import in_threads

    gate = threading.Event()

    def slow():  # finishes after the next one has
        assert gate.wait(30.0)
        return "first"

    def fast():
        gate.set()
        return "second"

    counts = []
    assert in_threads([slow, fast], 2, counts.append) == ["first", "second"]
    assert counts == [1, 2]
    assert in_threads([lambda: 1, lambda: 2], 1) == [1, 2]

    def broken():
        raise ValueError("a fit failed")

    with pytest.raises(ValueError, match="a fit failed"):
        in_threads([lambda: 0, broken, lambda: 2], 2)
