"""The certification bound measured near the boundary (`training.certification`, issue 11): how it
is computed from the runs, that the daemon uses it when a model file has it, and that a file
without it keeps exactly its old bound."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mavguard.config import DaemonConfig, FilterConfig
from mavguard.model import load_model
from mavguard.monitor import Monitor, MonitorSettings
from mavguard.setpoint_filter import error_bound_of, filter_bounds
from training.certification import CERT_GATE_COVERAGE, CERT_MIN_RUNS, certification_bound
from golden_decisions import MODEL as GOLDEN_MODEL  # the committed fixture, wherever pytest runs from

EPS_REF = 0.05


def _runs(n_near=50, n_far=40, n_noisy=60, seed=0):
    """Runs of a made-up fit: ``n_near`` at eps_ref within 0.1 of the boundary with small held-out
    errors, ``n_far`` at eps_ref far from it with large ones, ``n_noisy`` at 5 eps_ref near it with
    large ones. Returns ``(r, held, eps, near_errors)``."""
    rng = np.random.default_rng(seed)
    r_near = -rng.uniform(0.0, 0.099, n_near)  # held-out estimates farther from the boundary by err_near
    err_near = rng.uniform(0.0, 0.05, n_near)
    r_far = -rng.uniform(0.5, 2.0, n_far)
    r_noisy = -rng.uniform(0.0, 0.099, n_noisy)
    r = np.concatenate([r_near, r_far, r_noisy])
    held = np.concatenate([r_near - err_near, r_far + rng.uniform(0.3, 0.5, n_far), r_noisy - rng.uniform(0.3, 0.6, n_noisy)])
    eps = np.concatenate([np.full(n_near + n_far, EPS_REF), np.full(n_noisy, 5 * EPS_REF)])
    return r, held, eps, err_near


def test_the_bound_is_the_largest_held_out_overestimate_of_the_runs_nearest_the_boundary():
    r, held, eps, err_near = _runs()
    none = np.zeros(len(r), bool)
    cert = certification_bound(r, held, eps, EPS_REF, none)
    n = len(err_near)
    k = math.ceil((n + 1) * CERT_GATE_COVERAGE)
    assert cert["n"] == n and cert["coverage"] == n / (n + 1) and cert["runs_used"] == "eps <= eps_ref"
    assert cert["bound"] == cert["max"] == pytest.approx(err_near.max(), abs=1e-15)
    assert cert["conformal"] == pytest.approx(np.sort(err_near)[k - 1], abs=1e-15)
    assert cert["bound"] < 0.05  # the whole range would say far more:
    assert error_bound_of({"mean_err": float(np.abs(held - r).mean()), "sigma_err": float(np.abs(held - r).std()),
                           "r_err_max": float(np.abs(held - r).max())}, "k_sigma") > 0.5
    # the far runs and the noisy near ones do not move it
    r2, held2, eps2, _ = _runs()
    held2[n:] = r2[n:] - 3.0
    assert certification_bound(r2, held2, eps2, EPS_REF, none)["bound"] == cert["bound"]
    # one-sided: a critic that says a near run is nearer the boundary than it is (an underestimate,
    # which only refuses safe inputs) does not raise it; one that says farther does
    r3, held3, eps3, _ = _runs()
    held3[:5] = 0.0
    assert certification_bound(r3, held3, eps3, EPS_REF, none)["bound"] <= cert["bound"]
    held3[:5] = r3[:5] - 0.5
    assert certification_bound(r3, held3, eps3, EPS_REF, none)["bound"] == pytest.approx(0.5, abs=1e-12)


def test_the_band_widens_to_hold_the_fewest_runs_up_to_its_cap_and_too_few_low_runs_give_no_bound():
    from training.certification import CERT_BAND_MAX

    rng = np.random.default_rng(1)
    r = -np.concatenate([rng.uniform(0.0, 0.099, 10), rng.uniform(0.11, 0.24, 30), rng.uniform(0.5, 2.0, 20)])
    held, eps, none = r - 0.01, np.full(len(r), EPS_REF), np.zeros(len(r), bool)
    cert = certification_bound(r, held, eps, EPS_REF, none)
    assert cert["n"] == CERT_MIN_RUNS and 0.11 <= cert["band"] < CERT_BAND_MAX  # 10 near runs and the 30 next
    r[10:40] = -rng.uniform(0.3, 0.5, 30)  # the 40 nearest now reach beyond the cap: not near the boundary
    assert certification_bound(r, r - 0.01, eps, EPS_REF, none) is None
    few, held_f, eps_f, _ = _runs(n_near=20, n_far=CERT_MIN_RUNS - 21)
    assert certification_bound(few, held_f, eps_f, EPS_REF, np.zeros(len(few), bool)) is None
    near, held_n, eps_n, _ = _runs()
    assert certification_bound(near, held_n, eps_n, EPS_REF, None) is None  # the classifier's held-out errors unknown


def test_no_bound_where_the_classifier_is_wrong_held_out_beyond_where_the_critic_can_vouch():
    r, held, eps, _ = _runs()
    wrong = np.zeros(len(r), bool)
    cert0 = certification_bound(r, held, eps, EPS_REF, wrong)
    wrong[len(r) - 1] = True  # a run at 5 eps_ref: its observed label is not to be believed
    assert certification_bound(r, held, eps, EPS_REF, wrong) == {**cert0, "misclassified_runs": 0}
    near = 3  # wrong at a run where the critic says it is within its own overestimate: Theorem 2 allows it
    held[near], wrong[near] = -cert0["conformal"], True
    cert = certification_bound(r, held, eps, EPS_REF, wrong)
    assert cert["misclassified_runs"] == 1 and cert["misclassified_rbar"] == cert["conformal"]
    assert cert["bound"] == cert0["bound"]  # r[3]'s own overestimate is no larger than before
    far = 60  # wrong at eps_ref far from the boundary, where the critic says 0.8: the premise fails
    held[far], wrong[far] = -0.8, True
    assert certification_bound(r, held, eps, EPS_REF, wrong) is None


def test_with_a_sign_gate_the_bound_is_raised_to_where_the_classifier_is_wrong_instead_of_withheld():
    """The model's sign gate refuses what no run settles; the raised bound keeps the certificate from
    vouching at any run where the classifier was seen wrong (`certification_bound`'s ``gated``)."""
    r, held, eps, _ = _runs()
    wrong = np.zeros(len(r), bool)
    cert0 = certification_bound(r, held, eps, EPS_REF, wrong)
    assert certification_bound(r, held, eps, EPS_REF, wrong, gated=True) == cert0 and not cert0["raised"]
    near = 3  # within the critic's own overestimate: the largest score already covers it
    held[near], wrong[near] = -cert0["conformal"], True
    assert certification_bound(r, held, eps, EPS_REF, wrong, gated=True)["bound"] == cert0["bound"]
    far = 60
    held[far], wrong[far] = -0.8, True
    assert certification_bound(r, held, eps, EPS_REF, wrong) is None  # no gate: withheld, as before
    raised = certification_bound(r, held, eps, EPS_REF, wrong, gated=True)
    assert raised["raised"] and raised["bound"] == raised["max"] == raised["misclassified_rbar"] == 0.8
    assert raised["misclassified_runs"] == 2
    same = ("n", "coverage", "conformal", "band")  # the scores themselves are those of the ungated rule
    assert {k: raised[k] for k in same} == {k: cert0[k] for k in same}


def test_an_svm_fitted_to_a_regression_is_judged_by_that_regressions_k_fold_sign():
    from training.trainer import heldout_misclassified

    F = np.array([0.2, -0.1, 0.05, -0.3])
    cv = {"svm_valid": np.array([False, True, True, False]),
          "regressions": {"gp": np.array([0.1, 0.02, -0.01, -0.2]), "critic": np.array([0.1, -0.1, 0.1, 0.3])}}
    assert heldout_misclassified(cv, {"kind": "regression", "source": "gp"}, F).tolist() == [False, True, True, False]
    assert heldout_misclassified(cv, {"kind": "regression", "source": "critic"}, F).tolist() == [False, False, False, True]
    assert heldout_misclassified(cv, {"kind": "paper"}, F).tolist() == [True, True, False, False]  # the label SVM's


def test_an_old_model_file_keeps_exactly_its_old_bound(quadrotor_model):
    golden = load_model(GOLDEN_MODEL)
    for model in (golden, quadrotor_model):
        assert "certification" not in model.error_stats
        stats = model.error_stats
        old = min(stats.get("mean_err", stats["mean_weighted_err"]) + 4.0 * stats["sigma_err"], stats["r_err_max"])
        bound, strict, _ = filter_bounds(model, DaemonConfig().filter)
        assert bound == old and strict == max(stats["r_err_max"], old)
        assert (bound, strict) == filter_bounds(model, FilterConfig(error_bound_rule="k_sigma"))[:2]


def test_the_daemon_uses_the_near_boundary_bound_when_the_model_file_has_it(quadrotor_model, tmp_path):
    from mavguard.model import save_model

    cert = {"bound": 0.031, "max": 0.047, "coverage": 0.95, "n": 40}
    model = dataclasses.replace(quadrotor_model, error_stats={**quadrotor_model.error_stats, "certification": cert})
    save_model(model, tmp_path / "m.mgm")
    loaded = load_model(tmp_path / "m.mgm")  # the field survives the file
    assert loaded.error_stats["certification"] == cert
    sel = Monitor(loaded, MonitorSettings.of(DaemonConfig())).selector
    assert (sel.settings.error_bound, sel.settings.candidate_bound) == (0.031, 0.047)
    old = filter_bounds(quadrotor_model, DaemonConfig().filter)
    assert filter_bounds(loaded, FilterConfig(error_bound_rule="k_sigma"))[:2] == old[:2]  # asked for by name
    assert filter_bounds(loaded, FilterConfig(error_bound=0.2))[:2] == (0.2, 0.2)  # an explicit bound wins


def test_on_bar2_the_daemon_row_forwards_safe_requests_and_no_invalid_one_with_the_bound_a_fit_writes():
    """A sac fit of 80 runs writes the field; Table 1's daemon row then forwards most truly valid
    candidates as they are (the whole-range bound, 0.73, forwards none) and no truly invalid one,
    and the certificate passes no invalid one of 6,000 uniform inputs -- which it does with the
    bound at 0 and no sign gate, so the count can fail."""
    from training.bench import small_config
    from training.evaluate import table1
    from training.problems import get_problem
    from training.samplers import make_sampler
    from training.trainer import TrainConfig, fit

    problem = get_problem("bar2")
    model = fit(problem, make_sampler("sac"), TrainConfig(budget_runs=80, **small_config()), seed=0).model
    cert = model.error_stats["certification"]
    t = table1(model, problem, n=300, selector="daemon")
    assert t["error_bound"] == cert["bound"] and t["candidate_bound"] == max(cert["max"], cert["bound"])
    assert t["targets_invalid"] == 0 and t["certified_uniform"]["certified_invalid"] == 0
    assert t["valid_unchanged"] > 0.5 and t["no_target"] < 300
    old = dataclasses.replace(model, error_stats={k: v for k, v in model.error_stats.items() if k != "certification"})
    assert table1(old, problem, n=300, selector="daemon")["valid_unchanged"] < t["valid_unchanged"]
    # with the bound at 0 and without the sign gate (which alone refuses them here) it passes some,
    # and the share of the truly valid ones forwarded counts those alone
    zero = dataclasses.replace(model, error_stats={**model.error_stats, "certification": {"bound": 0.0, "max": 0.0}})
    bare = table1(dataclasses.replace(zero, gate=None), problem, n=300, selector="daemon")
    assert bare["certified_uniform"]["certified_invalid"] > 0 and bare["targets_invalid"] > 0
    assert bare["valid_unchanged"] <= 1.0
    assert table1(zero, problem, n=300, selector="daemon")["certified_uniform"]["certified_invalid"] < \
        bare["certified_uniform"]["certified_invalid"]
