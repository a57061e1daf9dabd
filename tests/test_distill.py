"""The distilled QoI critic (training/distill.py): closer to the truth near the boundary than the
MLP fitted to the same noisy runs, and held out honestly (each fold's GP never sees the fold)."""

from __future__ import annotations

import numpy as np

import training.trainer as trainer
from training.algorithm1 import History
from training.classifier import qoi_gp
from training.distill import DistillConfig, distill_inputs
from training.problems import get_problem
from training.trainer import TrainConfig, cross_validated_rewards, distilled_critic, qoi_critic, reward_of


def _noisy_runs(problem, n, seed, eps=0.05):
    rng = np.random.default_rng(seed)
    a = problem.box.uniform(n, rng)
    return problem.box.to_unit(a), problem.simulator.run(a, eps, rng).qois, np.full(n, eps)


def test_the_distilled_critic_is_closer_to_the_truth_near_the_boundary_than_the_run_trained_one():
    # the quadrotor's QoIs are smooth known functions; 200 uniform runs at 5 % noise
    problem = get_problem("quadrotor")
    X, Q, E = _noisy_runs(problem, 200, seed=3)
    gp = qoi_gp(X, Q, E, seed=0)
    runs = qoi_critic(X, Q, problem.envelope, seed=0)
    distilled = distilled_critic(gp, X, problem.envelope, seed=0)
    assert distilled.output == "qoi" and len(distilled.critics) == 1  # the daemon's format, unchanged
    a = problem.box.uniform(40_000, np.random.default_rng(9))
    f = problem.envelope.f_hat(problem.truth(a))
    near = np.abs(f) < 0.1
    x = problem.box.to_unit(a[near])
    err = {name: np.abs(c.reward(x) - reward_of(f[near])) for name, c in (("runs", runs), ("distilled", distilled))}
    print({k: (round(float(v.mean()), 4), round(float(np.quantile(v, 0.99)), 4)) for k, v in err.items()})
    assert err["distilled"].mean() < 0.8 * err["runs"].mean()
    assert np.quantile(err["distilled"], 0.99) < np.quantile(err["runs"], 0.99)


def test_distill_inputs_put_the_near_share_within_the_band_of_the_gp_boundary():
    problem = get_problem("quadrotor")
    X, Q, E = _noisy_runs(problem, 120, seed=4)
    gp = qoi_gp(X, Q, E, seed=0)
    cfg = DistillConfig(pool=5000, near=300, uniform=100)
    x = distill_inputs(gp, problem.envelope, problem.dim, np.random.default_rng(0), cfg)
    f = np.abs(problem.envelope.f_hat(gp(x)))
    assert len(x) == 400 and np.all(f[:300] < cfg.band)
    assert np.mean(f[300:] < cfg.band) < 0.5  # the uniform ones are not the near ones


def test_each_fold_critic_is_distilled_from_a_gp_fitted_without_that_fold(monkeypatch):
    problem = get_problem("bar2")
    X, Q, E = _noisy_runs(problem, 24, seed=5)
    F = problem.envelope.f_hat(Q)
    hist = History()
    for x, q, f, e in zip(X, Q, F, E):
        hist.x_unit.append(x); hist.qois.append(q); hist.f_hat.append(f); hist.eps.append(e); hist.cost.append(1.0)
        hist.rbar_before.append(np.nan)
    seen = []
    real = trainer.qoi_gp

    def spy(Xt, *args, **kw):
        seen.append(np.asarray(Xt).copy())
        return real(Xt, *args, **kw)

    monkeypatch.setattr(trainer, "qoi_gp", spy)
    cfg = TrainConfig(critic_folds=3, shipped_critic="qoi_distilled", distill=DistillConfig(pool=2000, near=100, uniform=50))
    held = cross_validated_rewards(hist, problem, 0, cfg)
    assert held is not None and np.all(np.isfinite(held))
    assert len(seen) == 3
    left_out = [np.array([not np.any(np.all(np.isclose(row, Xt), axis=1)) for row in X]) for Xt in seen]
    assert all(len(Xt) == 16 for Xt in seen)
    assert np.array_equal(np.sum(left_out, axis=0), np.ones(len(X)))  # every run is left out of exactly one GP


def test_a_fit_ships_a_distilled_critic_in_the_daemons_format_and_ranks_it_with_no_classifier_source():
    from training.samplers import make_sampler
    from training.trainer import fit

    problem = get_problem("bar2")
    cfg = TrainConfig(budget_runs=30, pool_size=3000, check_size=300, shipped_critic="qoi_distilled",
                      distill=DistillConfig(pool=3000, near=200, uniform=100))
    model = fit(problem, make_sampler("random"), cfg, seed=1).model
    plain = fit(problem, make_sampler("random"), TrainConfig(budget_runs=30, pool_size=3000, check_size=300), seed=1).model
    assert model.critic.output == "qoi" and model.error_stats["source"] == "3-fold"
    assert model.meta["train_config"]["shipped_critic"] == "qoi_distilled"
    errors = model.meta["classifier"].get("heldout_margin_error", {})
    assert "gp" in errors and "critic" not in errors  # the distilled critic is a copy of gp, not a source
    assert "critic" in plain.meta["classifier"].get("heldout_margin_error", {})
    a = problem.box.uniform(5000, np.random.default_rng(2))
    assert not np.allclose(model.critic_reward(a), plain.critic_reward(a))  # a different critic shipped
