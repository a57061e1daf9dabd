"""Tests of the stateless soft actor-critic (training/sac.py, paper Section III)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats
import torch

from mavguard.model import CriticParams
from training.sac import SACConfig, StatelessSAC


def _line_reward(x: np.ndarray) -> np.ndarray:
    """Toy bandit: the boundary is the line x0 = 0.3; r = -|x0 - 0.3| (eq. 11 shape)."""
    return -np.abs(x[:, 0] - 0.3)


def _oblique_reward(x: np.ndarray) -> np.ndarray:
    """Boundary x0 + x1 = 0.2, oblique to both axes."""
    return -np.abs(x[:, 0] + x[:, 1] - 0.2)


def _run_on_policy(sac: StatelessSAC, reward, n_runs: int, batch: int = 1) -> np.ndarray:
    """Algorithm 1's inner loop without the pool: sample, score, observe. Returns all inputs."""
    seen = []
    for _ in range(n_runs):
        x = sac.sample(batch)
        sac.observe(x, reward(x))
        seen.append(x)
    return np.concatenate(seen)


@pytest.fixture(scope="module")
def line_bandit() -> tuple[StatelessSAC, np.ndarray]:
    """Default config, 150 runs drawn from the policy itself."""
    sac = StatelessSAC(2, SACConfig(), seed=0)
    return sac, _run_on_policy(sac, _line_reward, 150)


@pytest.fixture(scope="module")
def oblique_bandit() -> StatelessSAC:
    sac = StatelessSAC(2, SACConfig(steps_per_sample=10), seed=1)
    _run_on_policy(sac, _oblique_reward, 100)
    return sac


# --- determinism ------------------------------------------------------------------------------


def _short_run(seed: int) -> tuple[np.ndarray, np.ndarray]:
    sac = StatelessSAC(3, SACConfig(steps_per_sample=3, hidden_sizes=(16, 16)), seed=seed)
    _run_on_policy(sac, lambda x: -np.abs(x.sum(axis=1)), 8, batch=2)
    grid = np.random.default_rng(7).uniform(-1, 1, (50, 3))
    return sac.sample(20), sac.predict_reward(grid)


def test_same_seed_same_samples_and_predictions():
    samples_a, pred_a = _short_run(seed=5)
    samples_b, pred_b = _short_run(seed=5)
    np.testing.assert_array_equal(samples_a, samples_b)
    np.testing.assert_array_equal(pred_a, pred_b)


def test_different_seed_different_samples_and_predictions():
    samples_a, pred_a = _short_run(seed=5)
    samples_b, pred_b = _short_run(seed=6)
    assert not np.allclose(samples_a, samples_b)
    assert not np.allclose(pred_a, pred_b)


def test_global_torch_state_is_left_alone():
    rng_before = torch.get_rng_state().clone()
    threads_before = torch.get_num_threads()
    sac = StatelessSAC(2, SACConfig(steps_per_sample=2), seed=0)
    _run_on_policy(sac, _line_reward, 3)
    sac.predict_reward(np.zeros((4, 2)))
    assert torch.equal(torch.get_rng_state(), rng_before)
    assert torch.get_num_threads() == threads_before


# --- learning on a toy bandit -------------------------------------------------------------------


def test_policy_concentrates_near_the_boundary(line_bandit):
    sac, seen = line_bandit
    uniform = np.random.default_rng(0).uniform(-1, 1, (10_000, 2))
    uniform_median = np.median(np.abs(uniform[:, 0] - 0.3))  # ~0.5
    last_median = np.median(np.abs(seen[-50:, 0] - 0.3))
    assert last_median < 0.5 * uniform_median
    # The irrelevant coordinate keeps its spread (entropy is free there), the relevant one shrinks.
    std = sac.policy_std()
    assert std[0] < 0.5 * std[1]
    assert abs(sac.policy_mean()[0] - 0.3) < 0.1


def test_critic_regresses_the_reward_on_held_out_points(line_bandit):
    sac, _ = line_bandit
    held_out = np.random.default_rng(1).uniform(-1, 1, (1000, 2))
    truth = _line_reward(held_out)
    mae = np.mean(np.abs(sac.predict_reward(held_out) - truth))
    constant_mae = np.mean(np.abs(truth - truth.mean()))  # ~0.3
    assert mae < 0.05  # measured ~0.005 over seeds 0-4
    assert mae < 0.2 * constant_mae


def test_full_covariance_aligns_with_an_oblique_boundary(oblique_bandit):
    x = oblique_bandit.sample(4000)
    # Spread along x0 + x1 = 0.2 and narrow across it: a negative correlation only a full
    # covariance can express (a diagonal Gaussian's coordinates are independent).
    assert np.corrcoef(x.T)[0, 1] < -0.3


def test_relabel_replaces_rewards_and_the_critic_follows():
    sac = StatelessSAC(2, SACConfig(steps_per_sample=5), seed=2)
    _run_on_policy(sac, _line_reward, 40)
    stored = sac.x_unit_
    new_rewards = -np.abs(stored[:, 0] + 0.3)  # the boundary moved
    sac.relabel(new_rewards)
    np.testing.assert_array_equal(sac.rewards_, new_rewards)
    assert sac.export_critic()["out_mean"] == pytest.approx(new_rewards.mean())
    sac.update(600)
    err = np.abs(sac.predict_reward(stored) - new_rewards)
    assert np.mean(err) < 0.05
    with pytest.raises(ValueError, match="rewards"):
        sac.relabel(new_rewards[:-1])


@pytest.mark.parametrize("n", [30, 600])  # one batch, and minibatches drawn by the critic's generator
def test_a_critic_trained_without_the_actor_is_the_same_critic(n):
    x = np.random.default_rng(5).uniform(-1.0, 1.0, (n, 3))
    r = -np.abs(x[:, 0] - 0.2 * x[:, 1])
    full, alone = (StatelessSAC(3, SACConfig(steps_per_sample=1), seed=6) for _ in range(2))
    full.observe(x, r)
    alone.observe(x, r, actor=False)
    for a, b in zip(full.export_critic()["critics"], alone.export_critic()["critics"]):
        for (wa, ba), (wb, bb) in zip(a, b):
            np.testing.assert_array_equal(wa, wb)
            np.testing.assert_array_equal(ba, bb)
    # the actor did not move without its steps, and did with them
    probe = np.random.default_rng(7).uniform(-0.9, 0.9, (50, 3))
    assert not np.allclose(full.log_prob(probe), alone.log_prob(probe))
    assert np.array_equal(alone.log_prob(probe), StatelessSAC(3, SACConfig(steps_per_sample=1), seed=6).log_prob(probe))


# --- the exported critic --------------------------------------------------------------------------


@pytest.mark.parametrize("twins", [True, False])
def test_the_exported_critic_loaded_as_critic_params_reproduces_predict_reward(twins):
    sac = StatelessSAC(3, SACConfig(twin_critics=twins, steps_per_sample=5), seed=3)
    _run_on_policy(sac, lambda x: -np.abs(x[:, 0] * x[:, 1] - 0.1) * 7.0, 15)
    export = sac.export_critic()
    x = np.random.default_rng(4).uniform(-1.2, 1.2, (500, 3))
    np.testing.assert_allclose(CriticParams.from_export(export).reward(x), sac.predict_reward(x), rtol=0, atol=1e-6)

    assert export["twins"] == (2 if twins else 1) == len(export["critics"])
    assert ("layers" in export) == (not twins)
    assert export["activation"] == "relu"
    assert isinstance(export["out_mean"], float) and isinstance(export["out_scale"], float)
    for layers in export["critics"]:
        fan_in = 3
        for weight, bias in layers:
            assert type(weight) is np.ndarray and weight.dtype == np.float64
            assert type(bias) is np.ndarray and bias.dtype == np.float64
            assert weight.shape[1] == fan_in and bias.shape == (weight.shape[0],)
            fan_in = weight.shape[0]
        assert fan_in == 1

    # The export is a snapshot: training on does not change it.
    before = CriticParams.from_export(export).reward(x)
    _run_on_policy(sac, lambda x: -np.abs(x[:, 2]), 3)
    np.testing.assert_array_equal(CriticParams.from_export(export).reward(x), before)
    assert not np.allclose(sac.predict_reward(x), before)


def test_predictions_before_any_data_are_zero():
    sac = StatelessSAC(2, seed=0)
    np.testing.assert_array_equal(sac.predict_reward(np.zeros((3, 2))), np.zeros(3))


# --- the squashed Gaussian ------------------------------------------------------------------------


def test_log_prob_is_the_tanh_corrected_gaussian_density():
    config = SACConfig(initial_log_std=-0.5)
    sac = StatelessSAC(1, config, seed=0)
    x = np.linspace(-0.999, 0.999, 301)[:, None]
    u = np.arctanh(x[:, 0])
    expected = scipy.stats.norm.logpdf(u, 0.0, np.exp(-0.5)) - np.log1p(-x[:, 0] ** 2)
    np.testing.assert_allclose(sac.log_prob(x), expected, rtol=1e-10, atol=1e-10)


def test_log_prob_of_a_full_covariance_policy_integrates_to_one(oblique_bandit):
    # Integrate pi over the box in the substitution x = tanh(v), with this test's own Jacobian:
    # int pi(x) dx = int pi(tanh v) prod(1 - tanh(v)^2) dv. A missing or wrong log-determinant
    # correction in log_prob, or a wrong Gaussian normalizer, moves this away from 1.
    v = np.linspace(-7.0, 7.0, 1401)
    dv = v[1] - v[0]
    vv = np.stack(np.meshgrid(v, v, indexing="ij"), axis=-1).reshape(-1, 2)
    x = np.tanh(vv)
    inside = np.all(np.abs(x) < 1.0, axis=1)
    density = np.exp(oblique_bandit.log_prob(x[inside])) * np.prod(1.0 - x[inside] ** 2, axis=1)
    assert density.sum() * dv**2 == pytest.approx(1.0, abs=2e-3)


def test_reparameterized_log_prob_matches_log_prob(oblique_bandit):
    # The actor loss uses the log pi of the reparameterized path; it must be the same density.
    with torch.no_grad():
        a, log_pi = oblique_bandit.rsample(500)
    np.testing.assert_allclose(log_pi.numpy(), oblique_bandit.log_prob(a.numpy()), atol=1e-8)


def test_samples_stay_in_the_open_box_with_a_wide_policy():
    sac = StatelessSAC(3, SACConfig(initial_log_std=1.99), seed=0)  # sigma ~7.3 before tanh
    x = sac.sample(20_000)
    assert x.shape == (20_000, 3)
    assert np.all(np.abs(x) < 1.0)
    log_pi = sac.log_prob(x)
    assert np.all(np.isfinite(log_pi))
    assert np.isfinite(-log_pi.mean())  # Monte Carlo entropy estimate


def test_policy_std_matches_monte_carlo(oblique_bandit):
    x = oblique_bandit.sample(20_000)
    np.testing.assert_allclose(oblique_bandit.policy_std(), x.std(axis=0), rtol=0.05)
    np.testing.assert_allclose(oblique_bandit.policy_mean(), np.median(x, axis=0), atol=0.05)


# --- validation -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"hidden_sizes": ()}, "hidden_sizes"),
        ({"hidden_sizes": (64, 0)}, "hidden_sizes"),
        ({"actor_lr": 0.0}, "actor_lr"),
        ({"critic_lr": -1e-3}, "critic_lr"),
        ({"alpha_lr": float("nan")}, "alpha_lr"),
        ({"initial_alpha": 0.0}, "initial_alpha"),
        ({"critic_weight_decay": -0.1}, "critic_weight_decay"),
        ({"target_entropy": float("inf")}, "target_entropy"),
        ({"log_std_min": 3.0}, "log_std_min"),
        ({"initial_log_std": 2.0}, "initial_log_std"),
        ({"steps_per_sample": 0}, "steps_per_sample"),
        ({"critic_steps_per_actor_step": 1.5}, "critic_steps_per_actor_step"),
        ({"batch_size": 0}, "batch_size"),
        ({"actor_batch_size": True}, "actor_batch_size"),
        ({"twin_critics": 1}, "twin_critics"),
        ({"torch_threads": 0}, "torch_threads"),
    ],
)
def test_config_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"SACConfig\.{field} = .*must be"):
        SACConfig(**kwargs)


def test_inputs_are_validated():
    with pytest.raises(ValueError, match="dim"):
        StatelessSAC(0)
    with pytest.raises(ValueError, match="seed"):
        StatelessSAC(2, seed=-1)
    sac = StatelessSAC(2, SACConfig(steps_per_sample=1), seed=0)
    with pytest.raises(ValueError, match=r"shape \(n, 2\)"):
        sac.observe(np.zeros((3, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="unit box"):
        sac.observe(np.full((1, 2), 1.5), np.zeros(1))
    with pytest.raises(ValueError, match="rewards"):
        sac.observe(np.zeros((2, 2)), np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match="open box"):
        sac.log_prob(np.ones((1, 2)))
    assert sac.n_samples_ == 0
