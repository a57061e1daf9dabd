"""The setpoint selector: certification, minimax selection, Algorithm 2, and their invariants."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavguard import loops
from mavguard.selector import Selector, SelectorSettings


def _settings(model, **kw):
    base = dict(error_bound=model.error_stats["r_err_max"])
    base.update(kw)
    return SelectorSettings(**base)


def _level(rates, phi=0.0, theta=0.0, psi=0.0):
    return np.array([phi, theta, psi, *rates], float)


def test_factorized_decisions_equal_the_model(quadrotor_model):
    sel = Selector(quadrotor_model, _settings(quadrotor_model))
    rng = np.random.default_rng(1)
    a = quadrotor_model.box.uniform(5, rng)
    s = quadrotor_model.box.uniform(3, rng)
    unit_a, unit_s = quadrotor_model.box.to_unit(a), quadrotor_model.box.to_unit(s)
    got = sel.decisions(unit_a[:, 3:], unit_s[:, :3])
    full = np.array([[np.r_[si[:3], ai[3:]] for si in s] for ai in a]).reshape(-1, 6)
    want = quadrotor_model.decision_function(full).reshape(5, 3)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-10)


def test_the_compiled_check_equals_the_model_and_the_pair_rule_written_out(quadrotor_model):
    """check() and path_min() run compiled loops (mavguard.loops): the decision at the measured
    state is the model's, rbar is the critic's, and the path value is the pair rule computed here
    in plain numpy from the segment's points."""
    s = _settings(quadrotor_model, path_points=6)
    sel = Selector(quadrotor_model, s)
    a = quadrotor_model.box.uniform(40, np.random.default_rng(4))
    for ai in a:
        c = sel.check(ai)
        assert c.decision == pytest.approx(quadrotor_model.decision_function(ai[None])[0], abs=1e-10)
        if not np.isnan(c.rbar):
            assert c.rbar == pytest.approx(quadrotor_model.critic_reward(ai[None])[0], abs=1e-12)
    t = np.linspace(0.0, 1.0, s.path_points + 1)
    want = []
    for ai in a:
        pts = np.repeat(ai[None], t.size, axis=0)
        pts[:, 3:] = t[:, None] * ai[3:]  # the anchor is zero rates
        r = np.abs(quadrotor_model.critic_reward(pts))
        h = np.linalg.norm(ai[3:]) / s.path_points
        want.append(min(r[-1], (0.5 * (r[:-1] + r[1:]) - 0.5 * sel.lipschitz * h).min()))
    np.testing.assert_allclose(sel.path_min(a), want, rtol=0, atol=1e-12)


def test_a_safe_request_is_returned_unchanged(quadrotor_model):
    sel = Selector(quadrotor_model, _settings(quadrotor_model))
    a = _level([0.3, -0.2, 0.1])
    assert sel.check(a).certified
    out = sel.select(a, np.random.default_rng(0))
    assert out.kind == "request" and out.distance == 0.0
    np.testing.assert_array_equal(out.a, a)


def test_an_unsafe_request_is_replaced_by_a_certified_nearby_one(quadrotor_model, quadrotor_problem):
    sel = Selector(quadrotor_model, _settings(quadrotor_model))
    a = _level([3.5, 0.5, 0.0])  # |phi_dot| = 3.5 > 2.5
    assert not quadrotor_problem.true_valid(a[None])[0]
    assert not sel.check(a).certified
    out = sel.select(a, np.random.default_rng(0))
    assert out.a is not None and out.kind in ("closest", "best_worst_case")
    assert sel.check(out.a).certified
    assert quadrotor_problem.true_valid(out.a[None])[0]
    np.testing.assert_array_equal(out.a[:3], a[:3])  # the measured state is never changed
    assert 0.0 < out.distance < np.linalg.norm(a[3:])  # closer than the fallback (zero rates)


def test_a_state_outside_the_box_is_never_certified(quadrotor_model):
    sel = Selector(quadrotor_model, _settings(quadrotor_model))
    a = _level([0.1, 0.0, 0.0], phi=1.3)  # roll beyond the trained ±pi/3
    assert not sel.check(a).in_box and not sel.check(a).certified
    assert sel.select(a, np.random.default_rng(0)).a is None


def test_nan_request_selects_nothing(quadrotor_model):
    sel = Selector(quadrotor_model, _settings(quadrotor_model))
    assert sel.select(_level([np.nan, 0, 0]), np.random.default_rng(0)).kind == "none"


def test_same_seed_same_selection(quadrotor_model):
    sel = Selector(quadrotor_model, _settings(quadrotor_model))
    a = _level([2.9, -2.8, 1.0], theta=0.3)
    one = sel.select(a, np.random.default_rng(7))
    two = sel.select(a, np.random.default_rng(7))
    assert one.kind == two.kind and (one.a is None) == (two.a is None)
    if one.a is not None:
        np.testing.assert_array_equal(one.a, two.a)


def _algorithm2_reference(model, a, rng, d, sigma):
    """Algorithm 2 as printed, one perturbation at a time (controllable dimensions only)."""
    best = a.copy()
    r_best = abs(model.critic_reward(best[None])[0])
    lo, hi = model.box.lo, model.box.hi
    noise = rng.normal(0.0, sigma, size=(d, 3))
    for i in range(d):
        ai = a.copy()
        ai[3:] += noise[i]
        valid = bool(np.all((ai >= lo) & (ai <= hi))) and model.decision_function(ai[None])[0] >= 0
        r = abs(model.critic_reward(ai[None])[0])
        if r > r_best and valid:
            best, r_best = ai, r
    ok = bool(np.all((best >= lo) & (best <= hi))) and model.decision_function(best[None])[0] >= 0
    return best if ok else None


@pytest.mark.parametrize("rates", [[0.5, 0.5, 0.0], [2.4, 0.0, 0.3], [3.5, 3.5, 3.5]])
def test_paper_mode_is_algorithm_2(quadrotor_model, rates):
    s = _settings(quadrotor_model, mode="paper", candidates=32, sigma_alpha=0.5)
    sel = Selector(quadrotor_model, s)
    a = _level(rates, theta=0.2)
    got = sel.select(a, np.random.default_rng(3))
    want = _algorithm2_reference(quadrotor_model, a, np.random.default_rng(3), 32, 0.5)
    if want is None:
        assert got.a is None
    else:
        np.testing.assert_allclose(got.a, want)


request_rates = st.lists(st.floats(-6.0, 6.0, allow_nan=False), min_size=3, max_size=3)
angles = st.lists(st.floats(-1.2, 1.2, allow_nan=False), min_size=2, max_size=2)
N_EXAMPLES, MIN_REACHED = 60, 30  # half the examples must return a setpoint to be checked


def test_never_returns_a_setpoint_the_svm_rejects(quadrotor_model):
    """Whatever the request (rates up to 6 rad/s, angles a little beyond the box), a setpoint the
    selector returns is one the SVM accepts, in the box, at the measured state. Requests it
    answers with nothing prove nothing, so at least ``MIN_REACHED`` of the ``N_EXAMPLES`` derandomized
    examples must reach the checks."""
    reached = {"minimax": 0, "paper": 0}

    @settings(max_examples=N_EXAMPLES, database=None)
    @given(rates=request_rates, att=angles, yaw=st.floats(-3.1, 3.1), seed=st.integers(0, 2**31 - 1),
           mode=st.sampled_from(["minimax", "paper"]))
    def case(rates, att, yaw, seed, mode):
        sel = Selector(quadrotor_model, _settings(quadrotor_model, mode=mode, sigma_alpha=0.3))
        a = _level(rates, att[0], att[1], yaw)
        out = sel.select(a, np.random.default_rng(seed))
        if out.a is None:
            return
        reached[mode] += 1
        assert quadrotor_model.predict_valid(out.a[None])[0]
        assert quadrotor_model.box.contains(out.a)[0]
        np.testing.assert_array_equal(out.a[:3], a[:3])
        if mode == "minimax":
            # its end point clears the bound (Theorem 2), and, picked as the closest, it is valid at
            # every perturbed state; its path may join the request's segment instead of running
            # straight from zero rates (PathMinima.walk), so check() need not certify it
            assert abs(quadrotor_model.critic_reward(out.a[None])[0]) >= sel.settings.error_bound - 1e-12
            if out.kind in ("request", "closest"):
                sel.judged.weights(a[:3])
                rows = np.repeat(out.a[None], len(sel.judged.rows), axis=0)
                rows[:, :3] = sel.judged.rows
                assert quadrotor_model.decision_function(rows).min() >= -5e-3  # the worst case is ranked in float32

    case()
    print(f"setpoints checked: {reached}")
    assert sum(reached.values()) >= MIN_REACHED, f"only {reached} of {N_EXAMPLES} examples returned a setpoint"
    assert min(reached.values()) > 0, f"a mode never returned a setpoint: {reached}"


def test_settings_are_checked():
    with pytest.raises(ValueError, match="mode"):
        SelectorSettings(mode="fastest")
    with pytest.raises(ValueError, match="sigma_alpha"):
        SelectorSettings(sigma_alpha=-1.0)


def test_a_replacement_must_clear_the_stricter_candidate_bound(quadrotor_model):
    loose, strict = 0.05, 0.5
    a = _level([3.5, 0.5, 0.0])
    rng = np.random.default_rng(0)
    picked = Selector(quadrotor_model, _settings(quadrotor_model, error_bound=loose)).select(a, rng)
    sel = Selector(quadrotor_model, _settings(quadrotor_model, error_bound=loose, candidate_bound=strict))
    out = sel.select(a, np.random.default_rng(0))
    assert picked.a is not None and sel.path_min(picked.a[None])[0] < strict  # the loose pick would not do
    assert out.a is None or sel.path_min(out.a[None])[0] >= strict
    assert sel.settings.candidate_bound == strict and sel.check(_level([0.3, -0.2, 0.1])).certified


def test_error_bound_rules_of_the_model_file_statistics():
    from mavguard.setpoint_filter import error_bound_of

    stats = {"mean_err": 0.02, "sigma_err": 0.01, "r_err_max": 0.3}
    assert error_bound_of(stats, "max") == 0.3
    assert error_bound_of(stats, "k_sigma", 4.0) == pytest.approx(0.06)
    assert error_bound_of(stats, "k_sigma", 100.0) == 0.3  # never above Theorem 2's own bound
    assert error_bound_of({"mean_weighted_err": 0.02, "sigma_err": 0.01}, "k_sigma", 2.0) == pytest.approx(0.04)
    assert error_bound_of({"r_err_max": 0.3}, "k_sigma") == 0.3
    assert error_bound_of({}, "k_sigma") is None


def _brute_force_pick(sel, a, rng):
    """The minimax rule with every candidate's own path walked (no shortcuts, no budget)."""
    s = sel.settings
    # the candidates as the selector's docstring has them: the request, line points towards zero rates, perturbations
    t = np.arange(1, s.line_candidates + 1) / (s.line_candidates + 1)
    cand = np.repeat(a[None, :], 1 + t.size + s.candidates, axis=0)
    cand[1: 1 + t.size, 3:] = a[3:] + t[:, None] * (0.0 - a[3:])
    cand[1 + t.size:, 3:] = a[3:] + rng.normal(0.0, s.sigma_alpha, size=(s.candidates, 3))
    sel.judged.weights(a[:3])  # the selector's perturbed states at a's measured state (drawn once per state)
    states = sel.judged.rows
    dec = np.array([[sel.model.decision_function(np.r_[st, c[3:]][None])[0] for st in states] for c in cand])
    nominal, worst = dec[:, 0], dec.min(axis=1)
    in_box = np.all((cand >= sel.model.box.lo) & (cand <= sel.model.box.hi), axis=1)
    ok = in_box & (nominal >= 0) & (sel.path_min(cand) >= s.candidate_bound)
    dist = np.linalg.norm(cand[:, 3:] - a[3:], axis=1)
    robust = np.flatnonzero(ok & (worst >= 0))
    if robust.size:
        return cand[robust[np.argmin(dist[robust])]]
    rest = np.flatnonzero(ok & (worst < 0))
    return cand[rest[np.argmax(worst[rest])]] if rest.size else None


def test_the_fast_minimax_search_agrees_with_walking_every_path(quadrotor_model):
    settings = _settings(quadrotor_model, error_bound=0.05, candidate_bound=0.1, max_path_checks=4096)
    sel = Selector(quadrotor_model, settings)
    rng = np.random.default_rng(11)
    box = quadrotor_model.box
    agree, n = 0, 150
    for k in range(n):
        a = np.r_[rng.uniform(box.lo[:3] * 0.8, box.hi[:3] * 0.8), rng.uniform(box.lo[3:], box.hi[3:])]
        fast = sel.select(a, np.random.default_rng(k))
        ref = _brute_force_pick(sel, a, np.random.default_rng(k))
        if fast.a is not None:  # whatever the shortcuts, what comes out is valid and clears the bound at its end
            assert quadrotor_model.decision_function(fast.a[None])[0] >= 0
            assert abs(quadrotor_model.critic_reward(fast.a[None])[0]) >= 0.1
        agree += (fast.a is None and ref is None) or (fast.a is not None and ref is not None and np.allclose(fast.a, ref))
    # the line candidates' paths are read off the request's segment, a different grid of the same
    # spacing, and a perturbed candidate's path joins that segment instead of running straight from
    # zero rates (PathMinima.walk): a candidate whose path grazes the bound can come out either way
    print(f"fast search agrees with walking every path in {agree} of {n} requests")
    assert agree >= 0.9 * n, f"{agree} of {n} agree"


def test_the_pair_rule_refuses_a_boundary_crossed_between_two_path_points(quadrotor_model):
    """|f| falls 0.4 per unit and crosses zero midway between two points 0.5 apart: each point
    shows |rbar| = 0.1 >= b = 0.05, so the smallest point alone clears the bound; the pair rule,
    which knows that a zero fits between two points L h apart, does not."""
    sel = Selector(quadrotor_model, _settings(quadrotor_model, margin_lipschitz=0.4, path_points=2))
    r = np.array([[-0.3, -0.1, -0.1]])  # s = 0, 0.5, 1 on a segment 1.0 long; f crosses 0 at s = 0.75
    assert np.abs(r).min() >= 0.05
    assert loops.path_value(r, np.array([1.0]), sel.lipschitz)[0] < 0.05
    far = np.array([[-0.5, -0.4, -0.35]])
    assert loops.path_value(far, np.array([1.0]), sel.lipschitz)[0] >= 0.05  # no zero fits between these
    # a critic that fails (NaN) anywhere on the path certifies nothing, as numpy's minimum would have it
    for p in range(3):
        broken = far.copy()
        broken[0, p] = np.nan
        assert not loops.path_value(broken, np.array([1.0]), sel.lipschitz)[0] >= 0.05


def test_the_estimated_lipschitz_constant_bounds_the_true_margins(quadrotor_model):
    sel = Selector(quadrotor_model, _settings(quadrotor_model))
    # the quadrotor margin changes by 1/2.5 per rad/s of phi_dot and up to sqrt(1 + 3/4)/3.5 per rad/s through p
    assert 0.4 <= sel.lipschitz < 2.0


def test_nothing_truly_invalid_is_certified_or_selected_with_the_pair_rule(quadrotor_model, quadrotor_problem):
    """A seeded sweep over the box with the Monitor's bounds (mean + 4 sigma for a request as it is,
    r_err_max for a replacement). With eight path points and no allowance between them (the rule
    before this one) four requests whose segment from zero rates crosses the boundary between two
    points are certified and would be forwarded unchanged; with the pair rule none."""
    from mavguard.setpoint_filter import error_bound_of

    stats = quadrotor_model.error_stats
    loose, strict = error_bound_of(stats), error_bound_of(stats, "max")
    box = quadrotor_model.box

    def invalid_out(**kw):
        sel = Selector(quadrotor_model, SelectorSettings(error_bound=loose, candidate_bound=max(loose, strict), **kw))
        rng, bad = np.random.default_rng(3), 0
        for k in range(4000):
            a = np.r_[rng.uniform(box.lo[:3] * 0.9, box.hi[:3] * 0.9), rng.uniform(box.lo[3:], box.hi[3:])]
            out = a if sel.check(a).certified else sel.select(a, np.random.default_rng(k)).a
            bad += out is not None and not quadrotor_problem.true_valid(out[None])[0]
        return bad

    assert invalid_out(path_points=8, margin_lipschitz=0.0) > 0
    assert invalid_out() == 0



_NO_NEW_SPECIALIZATION = """
import json, sys
import numpy as np
from mavguard import loops
from mavguard.model import load_model
from mavguard.selector import Selector, SelectorSettings

model = load_model(sys.argv[1])
sel = Selector(model, SelectorSettings(error_bound=model.error_stats["r_err_max"], max_path_checks=4))  # warms
warm = {n: len(getattr(loops, n).signatures) for n in dir(loops) if hasattr(getattr(loops, n), "signatures")}
rng, box = np.random.default_rng(0), model.box
wide = np.zeros((6, 3), np.float32)
for k in range(300):
    a = np.r_[rng.uniform(box.lo[:3] * 0.8, box.hi[:3] * 0.8), rng.uniform(box.lo[3:], box.hi[3:])]
    if k % 2:
        wide[:, 0] = a
        a = wide[:, 0]  # strided and float32
    if not sel.check(a).certified:
        sel.select(a, np.random.default_rng(k))
sel.path_min(box.uniform(5, rng)[:, ::1])
print(json.dumps({n: len(getattr(loops, n).signatures) - c for n, c in warm.items() if len(getattr(loops, n).signatures) > c}))
"""


def test_decisions_use_only_the_loops_compiled_at_start(quadrotor_model_file):
    """A fresh process: after the Selector's start (loops.warm), 300 decisions of every kind, with
    contiguous, strided and float32 inputs, add no specialization of any kernel (one would be
    compiled in the setpoint's path, for seconds)."""
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _NO_NEW_SPECIALIZATION, str(quadrotor_model_file)],
                         capture_output=True, text=True, timeout=120, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == {}
