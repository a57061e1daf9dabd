"""The seven built-in problems: truths against the raw inequalities, noise spread, cost models, test sets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavguard.box import InputBox
from mavguard.errors import ConfigError
from training.problem import COST_MODELS, TEST_SET_SIZE, cost_of
from training.problems import BUILTIN, NoisyAnalytic, get_problem

PROPS = settings(max_examples=150, deadline=None, derandomize=True, database=None)

EXPECTED_SHARE = {
    "bar2": 0.447, "bar10": 0.501, "nonconvex": 0.441, "multimodal": 0.305,
    "disjoint2": 0.221, "disjoint4": 0.252, "quadrotor": 0.365,
}

PI3 = math.pi / 3
EXPECTED_BOX = {
    "bar2": ([1.0] * 2, [10.0] * 2),
    "bar10": ([1.0] * 10, [10.0] * 10),
    "nonconvex": ([0.0, 0.0], [10.0, 10.0]),
    "multimodal": ([-4.0, -3.0], [7.0, 8.0]),
    "disjoint2": ([-3.0] * 2, [3.0] * 2),
    "disjoint4": ([-3.0] * 4, [3.0] * 4),
    "quadrotor": ([-PI3, -PI3, -math.pi, -4.0, -4.0, -4.0], [PI3, PI3, math.pi, 4.0, 4.0, 4.0]),
}


# The raw inequalities of DESIGN.md's table, written again without the envelope: (value, limit) pairs
# whose sign decides, so that points on a boundary can be set aside. Each returns (valid, distance).
def _raw_bar(a, u0):
    u = sum((1.0 / len(a)) / e for e in a)
    return u <= u0, u0 - u


def _raw(name, a):
    if name == "bar2":
        return 0.5 / a[0] + 0.5 / a[1] <= 0.2, 0.2 - (0.5 / a[0] + 0.5 / a[1])
    if name == "bar10":
        return _raw_bar(a, 0.25)
    if name == "nonconvex":
        f = a[0] - abs(math.tan(a[1] / 2 + 2))
        return f < 3, 3 - f
    if name == "multimodal":
        f = (a[0] + 4) * (a[1] - 1) / 20 - math.sin(5 * a[0] / 2)
        return f > 1, f - 1
    if name in ("disjoint2", "disjoint4"):
        prod = math.prod(a)
        return prod > 2, prod - 2
    if name == "quadrotor":
        phi, theta, psi, phi_dot, theta_dot, psi_dot = a
        p = phi_dot - psi_dot * math.sin(theta)
        ok = abs(p) < 3.5 and abs(phi_dot) < 2.5 and abs(theta_dot) < 2.5
        return ok, min(3.5 - abs(p), 2.5 - abs(phi_dot), 2.5 - abs(theta_dot))
    raise KeyError(name)


@st.composite
def problem_point(draw):
    name = draw(st.sampled_from(BUILTIN))
    lo, hi = EXPECTED_BOX[name]
    a = [draw(st.floats(min_value=l, max_value=h)) for l, h in zip(lo, hi)]
    return name, np.asarray(a)


@pytest.fixture(scope="module")
def problems():
    return {name: get_problem(name) for name in BUILTIN}


def test_builtin_names():
    assert BUILTIN == ("bar2", "bar10", "nonconvex", "multimodal", "disjoint2", "disjoint4", "quadrotor")


@pytest.mark.parametrize("name", BUILTIN)
def test_boxes_are_the_documented_domains(name):
    p = get_problem(name)
    lo, hi = EXPECTED_BOX[name]
    assert p.name == name
    assert p.dim == len(lo)
    np.testing.assert_allclose(p.box.lo, lo)
    np.testing.assert_allclose(p.box.hi, hi)


@PROPS
@given(point=problem_point())
def test_margin_sign_equals_validity(point):
    name, a = point
    p = get_problem(name)
    y = p.truth(a[None, :])
    f = p.envelope.f_hat(y)
    assert f.shape == (1,)
    np.testing.assert_array_equal(p.envelope.valid(y), f >= 0)
    np.testing.assert_array_equal(p.true_valid(a), f >= 0)
    assert p.envelope.reward(y)[0] == -abs(f[0])


@PROPS
@given(point=problem_point())
def test_validity_matches_raw_inequality(point):
    name, a = point
    ok, distance = _raw(name, list(a))
    if not math.isfinite(distance) or abs(distance) < 1e-9:
        return  # on a boundary (strict vs non-strict) or at a pole of tan: not a disagreement
    assert bool(get_problem(name).true_valid(a)[0]) == ok, (name, a, distance)


@pytest.mark.parametrize("name, a, valid", [
    ("bar2", [5.0, 5.0], True),            # u = 0.2, the boundary counts as valid
    ("bar2", [4.0, 4.0], False),           # u = 0.25
    ("bar2", [10.0, 10.0], True),          # u = 0.1
    ("bar10", [4.1] * 10, True),           # u = 0.244
    ("bar10", [3.9] * 10, False),          # u = 0.256
    ("nonconvex", [2.0, 2 * (math.pi - 2)], True),   # tan(pi) = 0: f = 2
    ("nonconvex", [4.0, 2 * (math.pi - 2)], False),  # f = 4
    ("multimodal", [0.0, 0.0], False),     # f = -0.2
    ("multimodal", [6.0, 8.0], True),      # f = 3.5 - sin(15) ~ 2.85
    ("disjoint2", [2.0, 2.0], True),
    ("disjoint2", [-2.0, -2.0], True),
    ("disjoint2", [-2.0, 2.0], False),
    ("disjoint4", [1.5, 1.5, -1.5, -1.5], True),  # 5.06
    ("disjoint4", [1.0, 1.0, 1.0, 1.9], False),
    ("quadrotor", [0.0, 0.5, 0.0, 1.0, 1.0, -3.9], True),   # p = 1 + 3.9 sin(0.5) = 2.87
    ("quadrotor", [0.0, 0.9, 0.0, 2.0, 0.0, -3.0], False),  # p = 2 + 3 sin(0.9) = 4.35
    ("quadrotor", [0.0, 0.0, 0.0, 2.6, 0.0, 0.0], False),   # |phi_dot| > 2.5
    ("quadrotor", [0.0, 0.0, 0.0, 0.0, -2.6, 0.0], False),  # |theta_dot| > 2.5
    ("quadrotor", [1.0, -1.0, 3.0, -2.4, 2.4, 1.0], True),  # p = -2.4 + sin(1) = -1.56
])
def test_spot_checks(name, a, valid):
    assert bool(get_problem(name).true_valid(np.asarray(a))[0]) is valid


def test_quadrotor_qois_are_p_phi_dot_theta_dot():
    p = get_problem("quadrotor")
    assert p.envelope.qois == ("p", "phi_dot", "theta_dot")
    a = np.array([[0.3, -0.7, 2.0, 1.5, -0.5, 2.5]])
    np.testing.assert_allclose(p.truth(a), [[1.5 - 2.5 * math.sin(-0.7), 1.5, -0.5]])


@pytest.mark.parametrize("name", BUILTIN)
def test_share_of_test_set_agrees_with_raw_inequality(name, problems):
    p = problems[name]
    raw = np.array([_raw(name, list(row))[0] for row in p.test_set])
    assert np.count_nonzero(raw != p.test_labels) <= 2  # only exact-boundary ties may differ
    assert p.valid_share() == pytest.approx(EXPECTED_SHARE[name], abs=0.02)


@pytest.mark.parametrize("name", BUILTIN)
def test_test_set_is_seeded_and_inside_the_box(name, problems):
    p = problems[name]
    t = p.test_set
    assert t.shape == (TEST_SET_SIZE, p.dim) == (10_000, p.dim)
    assert p.box.contains(t).all()
    np.testing.assert_array_equal(t, get_problem(name).test_set)       # a fresh object: same rows
    np.testing.assert_array_equal(t, get_problem(name, "iterative", 0.1).test_set)
    assert p.test_set is t                                              # cached
    # it covers the box: every unit coordinate reaches near both ends
    x = p.box.to_unit(t)
    assert np.all(x.min(0) < -0.99) and np.all(x.max(0) > 0.99)


def test_test_sets_differ_between_problems(problems):
    unit = {n: problems[n].box.to_unit(problems[n].test_set) for n in ("bar2", "nonconvex", "multimodal", "disjoint2")}
    names = sorted(unit)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert not np.allclose(unit[a], unit[b]), (a, b)


# ------------------------------------------------------------------------------------- noise


@pytest.mark.parametrize("name, a", [
    ("bar2", [2.0, 3.0]),
    ("multimodal", [6.0, 8.0]),
    ("disjoint2", [-2.5, 1.5]),
])
@pytest.mark.parametrize("eps", [0.01, 0.1])
def test_noise_has_configured_spread(name, a, eps):
    p = get_problem(name)
    n = 20_000
    y_true = p.truth(np.asarray([a]))[0, 0]
    out = p.run(np.tile(a, (n, 1)), eps, np.random.default_rng(2024))
    assert out.qois.shape == (n, 1) and out.cost.shape == (n,)
    rel = (out.qois[:, 0] - y_true) / abs(y_true)
    # sample std of N(0, eps^2): relative standard error 1/sqrt(2n) = 0.5 %; 3 % is six of them
    assert abs(rel.std(ddof=1) / eps - 1.0) < 0.03
    assert abs(rel.mean()) < 4 * eps / math.sqrt(n)


def test_noise_per_qoi_and_per_row_tolerance():
    p = get_problem("quadrotor")
    n = 20_000
    a = np.array([0.2, 0.4, 1.0, 1.2, -0.8, 2.0])
    y_true = p.truth(a[None, :])[0]
    eps = np.where(np.arange(n) % 2 == 0, 0.02, 0.2)
    out = p.run(np.tile(a, (n, 1)), eps, np.random.default_rng(99))
    rel = (out.qois - y_true) / np.abs(y_true)
    for e, rows in ((0.02, rel[0::2]), (0.2, rel[1::2])):
        np.testing.assert_allclose(rows.std(axis=0, ddof=1) / e, 1.0, atol=0.04)
        assert np.all(np.abs(rows.mean(axis=0)) < 4 * e / math.sqrt(len(rows)))
    # the QoIs get independent noise
    c = np.corrcoef(rel[0::2].T)
    assert np.all(np.abs(c[np.triu_indices(3, 1)]) < 0.05)


def test_noise_is_seeded_and_zero_tolerance_is_exact():
    p = get_problem("bar10")
    a = p.box.uniform(50, np.random.default_rng(1))
    r1 = p.run(a, 0.05, np.random.default_rng(5))
    r2 = p.run(a, 0.05, np.random.default_rng(5))
    np.testing.assert_array_equal(r1.qois, r2.qois)
    assert not np.array_equal(r1.qois, p.run(a, 0.05, np.random.default_rng(6)).qois)
    sim = NoisyAnalytic(p.truth)
    with np.errstate(divide="ignore"):
        np.testing.assert_array_equal(sim.run(a, 0.0, np.random.default_rng(0)).qois, p.truth(a))


# -------------------------------------------------------------------------------------- cost


@pytest.mark.parametrize("model", COST_MODELS)
@pytest.mark.parametrize("eps_ref", [0.05, 0.01, 0.2])
def test_one_run_at_eps_ref_costs_exactly_one(model, eps_ref):
    assert cost_of(eps_ref, eps_ref, model) == 1.0
    p = get_problem("bar2", cost_model=model, eps_ref=eps_ref)
    out = p.run([[2.0, 3.0]], eps_ref, np.random.default_rng(0))
    assert out.cost.tolist() == [1.0]


@PROPS
@given(eps=st.floats(min_value=1e-4, max_value=1.0), ratio=st.floats(min_value=1.0 + 1e-6, max_value=100.0),
       eps_ref=st.sampled_from([0.01, 0.05, 0.1]))
def test_cost_falls_as_tolerance_grows(eps, ratio, eps_ref):
    looser = eps * ratio
    mc = cost_of([eps, looser], eps_ref, "monte_carlo")
    assert mc[0] > mc[1] > 0
    assert mc[0] == pytest.approx((eps_ref / eps) ** 2, rel=1e-12)
    it = cost_of([eps, looser], eps_ref, "iterative")
    assert it[0] >= it[1] >= 1.0
    if looser <= eps_ref:  # both at least as tight as eps_ref: strictly on the log branch
        assert it[0] > it[1]
        assert it[0] == pytest.approx(1.0 + math.log(eps_ref / eps) / math.log(2), rel=1e-12)


def test_cost_values_by_hand():
    np.testing.assert_allclose(cost_of([0.025, 0.05, 0.1], 0.05, "monte_carlo"), [4.0, 1.0, 0.25])
    np.testing.assert_allclose(cost_of([0.0125, 0.025, 0.05, 0.1, 1.0], 0.05, "iterative"), [3.0, 2.0, 1.0, 1.0, 1.0])


def test_run_reports_cost_per_row():
    p = get_problem("disjoint2", cost_model="monte_carlo", eps_ref=0.05)
    out = p.run(np.zeros((3, 2)) + 1.0, [0.025, 0.05, 0.1], np.random.default_rng(0))
    np.testing.assert_allclose(out.cost, [4.0, 1.0, 0.25])


def test_bad_cost_model_and_eps_ref():
    with pytest.raises(ConfigError, match=r"cost_model: 'quadratic' is not a cost model.*monte_carlo, iterative"):
        cost_of(0.1, 0.05, "quadratic")
    with pytest.raises(ConfigError, match=r"cost_model.*allowed: monte_carlo, iterative"):
        get_problem("bar2", cost_model="quadratic")
    with pytest.raises(ConfigError, match=r"noise: 0.0 must be positive"):
        get_problem("bar2", eps_ref=0.0)


def test_unknown_problem_lists_the_builtins():
    with pytest.raises(ConfigError, match=r"problem: 'bar3'.*allowed: bar2, bar10, nonconvex, multimodal, disjoint2, disjoint4, quadrotor, PROBLEM\.yaml"):
        get_problem("bar3")


def test_summary_keys(problems):
    s = problems["quadrotor"].summary()
    assert {"name", "dim", "valid_share", "limits", "qois", "inputs"} <= set(s)
    assert s["dim"] == 6 and len(s["limits"]) == 6
    assert {"qoi": "p", "kind": "min", "value": -3.5, "scale": 3.5} in s["limits"]


def test_problem_without_truth_says_so():
    from training.problem import Problem
    from mavguard.envelope import Envelope, Limit

    p = Problem("blind", InputBox(("a",), (0.0,), (1.0,)), Envelope(("y",), (Limit("y", "max", 1.0),)), simulator=None)
    with pytest.raises(ConfigError, match=r"problems\.blind\.truth: this problem has no noise-free truth"):
        p.true_valid([[0.5]])
    assert p.summary()["valid_share"] is None
