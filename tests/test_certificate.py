"""The selector's parts on their own: the factored SVM kernel, the judged states, the path certificate."""

from __future__ import annotations

import numpy as np
import pytest

from mavguard.certificate import PathCertificate, PathMinima
from mavguard.svm_kernel import FactoredKernel, JudgedStates

CONTROLS = (3, 4, 5)


def _full(state_rows, a):
    rows = np.repeat(np.asarray(a, float)[None], len(state_rows), axis=0)
    rows[:, :3] = state_rows
    return rows


def test_the_judged_states_are_the_state_its_cross_and_seeded_draws_once_per_state(quadrotor_model):
    kernel = FactoredKernel(quadrotor_model.svm, quadrotor_model.box, CONTROLS)
    judged = JudgedStates(kernel, sigma_state=0.02, perturbations=6, seed=3)
    state = np.array([0.1, -0.2, 0.3])
    judged.weights(state)
    rows = judged.rows.copy()
    assert rows.shape == (1 + 6 + 6, 3)
    np.testing.assert_array_equal(rows[0], state)
    np.testing.assert_allclose(rows[1:4] - state, 0.02 * np.eye(3), atol=1e-15)
    np.testing.assert_allclose(rows[4:7] - state, -0.02 * np.eye(3), atol=1e-15)
    assert 0.0 < np.abs(rows[7:] - state).max() < 0.02 * 6  # N(0, 0.02): within 6 sigma
    judged.weights(state.copy())  # the same state: no new draw
    np.testing.assert_array_equal(judged.rows, rows)
    judged.weights(state + 0.01)  # a new state: new draws
    assert not np.allclose(judged.rows[7:] - (state + 0.01), rows[7:] - state)
    again = JudgedStates(kernel, sigma_state=0.02, perturbations=6, seed=3)
    again.weights(state)
    np.testing.assert_array_equal(again.rows, rows)  # seeded


def test_the_factored_decisions_are_the_models_at_every_judged_state(quadrotor_model):
    kernel = FactoredKernel(quadrotor_model.svm, quadrotor_model.box, CONTROLS)
    judged = JudgedStates(kernel, sigma_state=0.05, perturbations=4, seed=0)
    rng = np.random.default_rng(2)
    cand = quadrotor_model.box.uniform(30, rng)
    cand[:, :3] = cand[0, :3]
    w = judged.weights(cand[0, :3])
    want = np.array([quadrotor_model.decision_function(_full(judged.rows, c)) for c in cand])
    got64 = np.array([kernel.decisions64(c, w) for c in cand])
    np.testing.assert_allclose(got64, want, rtol=0, atol=1e-10)
    got32 = kernel.search32(cand, judged.w32) + kernel.intercept  # float32: the search's ranking only
    # float32 rounding of each sum: its inputs, exponentials and additions each round at eps32, on
    # terms whose magnitudes add up to |k_c| @ |w| (this fixture: ~1e5, so a few hundredths; the
    # last bits are the CPU's BLAS kernel's: 0.041 on an AMD EPYC, under 5e-3 on the machine before)
    terms = np.abs(kernel.kernel(quadrotor_model.box.to_unit(cand)[:, CONTROLS] * kernel.ks_c, kernel.control_factor)) @ np.abs(w)
    np.testing.assert_array_less(np.abs(got32 - want), 8 * np.finfo(np.float32).eps * terms)


def test_controls_must_index_the_input(quadrotor_model):
    with pytest.raises(ValueError, match="must index the 6 input dimensions"):
        FactoredKernel(quadrotor_model.svm, quadrotor_model.box, (3, 6))
    with pytest.raises(ValueError, match="must index"):
        FactoredKernel(quadrotor_model.svm, quadrotor_model.box, ())


def _certificate(model, critic="model", path_points=6, lipschitz=0.5, line_candidates=4):
    return PathCertificate(model.critic if critic == "model" else critic, model.box, CONTROLS, np.zeros(3),
                           path_points, line_candidates, lipschitz)


def test_without_points_between_the_path_is_theorem_2_at_the_input(quadrotor_model):
    cert = _certificate(quadrotor_model, path_points=0)
    a = quadrotor_model.box.uniform(20, np.random.default_rng(6))
    np.testing.assert_allclose(cert.path_min(a), np.abs(quadrotor_model.critic_reward(a)), rtol=0, atol=1e-12)


def test_without_a_critic_every_path_clears_and_every_candidate_too(quadrotor_model):
    cert = _certificate(quadrotor_model, critic=None)
    a = quadrotor_model.box.uniform(3, np.random.default_rng(6))
    assert np.all(cert.path_min(a) == np.inf)
    minima = PathMinima(cert, a, np.arange(1, 3), bound=0.1, budget=4)
    assert np.all(minima.value == np.inf) and not minima.pending.any()


def test_the_request_value_is_the_path_min_of_its_segment_and_is_kept(quadrotor_model):
    cert = _certificate(quadrotor_model)
    a = np.array([0.1, 0.2, 0.0, 1.5, -1.0, 0.5])
    assert not cert.has_path(a)
    rbar, value = cert.request_value(a)
    assert cert.has_path(a) and not cert.has_path(a + 0.01)
    # the critic on the segment's points at once, and on ``a`` alone: one BLAS call each, whose last
    # bit may differ between a batch and a lone row on some CPUs (1 ulp on an AMD EPYC)
    assert rbar == pytest.approx(quadrotor_model.critic_reward(a[None])[0], rel=4 * np.finfo(float).eps, abs=0)
    assert value == cert.path_min(a)[0]


def test_line_candidates_read_their_paths_off_the_requests_segment(quadrotor_model):
    """A line candidate's value is the pair rule over the request's grid up to the last point before
    it, then the pair to its own end point: no lower than the straight path from the anchor with the
    same spacing would give by more than the critic's own variation on that spacing, and never above
    the value at its end point."""
    cert = _certificate(quadrotor_model, path_points=8)
    a = np.array([0.0, 0.1, 0.0, 2.0, 1.0, -0.5])
    t = np.arange(1, 5) / 5
    cand = np.repeat(a[None], 5, axis=0)
    cand[1:, 3:] = a[3:] + t[:, None] * (0.0 - a[3:])
    minima = PathMinima(cert, cand, np.arange(1, 5), bound=0.0, budget=0)
    ends = np.abs(quadrotor_model.critic_reward(cand))
    np.testing.assert_allclose(np.abs(minima.ends), ends, rtol=0, atol=1e-12)
    assert np.all(minima.value <= ends + 1e-12)
    straight = cert.path_min(cand)
    np.testing.assert_allclose(minima.value[0], straight[0], rtol=0, atol=1e-12)  # the request: its own segment
    np.testing.assert_allclose(minima.value[1:], straight[1:], rtol=0, atol=0.05)


def test_a_candidates_bound_and_budget_are_its_own(quadrotor_model):
    """PathMinima takes the bound and the budget it is given: a budget of 0 walks no path and leaves
    every pending perturbed candidate uncertified; a budget for all of them walks every one."""
    cert = _certificate(quadrotor_model, path_points=8, line_candidates=0)
    a = np.array([0.0, 0.1, 0.0, 0.5, 0.2, 0.0])
    cand = np.repeat(a[None], 4, axis=0)
    cand[1:, 3:] += np.random.default_rng(1).normal(0.0, 0.1, size=(3, 3))
    order = np.arange(4)
    minima = PathMinima(cert, cand, order[1:], bound=0.0, budget=0)
    assert minima.pending[1:].all()  # every end clears a bound of 0
    minima.walk(order, 1)
    assert not minima.pending.any() and np.all(minima.value[1:] == -np.inf)
    walked = PathMinima(cert, cand, order[1:], bound=0.0, budget=3)
    walked.walk(order, 1)
    assert not walked.pending.any() and np.all(np.isfinite(walked.value[1:]))
    assert np.all(walked.value[1:] <= np.abs(walked.ends[1:]))  # a path clears no more than its end
