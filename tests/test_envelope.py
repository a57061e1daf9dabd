"""The envelope: normalized margins, f_hat, validity and reward (DESIGN.md "The envelope", eq. 1-3, 11)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavguard.envelope import Envelope, Limit
from mavguard.errors import ConfigError

PROPS = settings(max_examples=200, deadline=None, derandomize=True, database=None)

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
positive = st.floats(min_value=1e-3, max_value=1e6, allow_nan=False, allow_infinity=False)


# ------------------------------------------------------------------------------------ Limit


@PROPS
@given(y_max=positive, y=finite)
def test_max_limit_with_positive_value_is_one_minus_ratio(y_max, y):
    m = Limit("y", "max", y_max).margin(y)
    assert m == pytest.approx(1.0 - y / y_max, rel=1e-12, abs=1e-12)


@PROPS
@given(y_min=positive, y=finite)
def test_min_limit_scales_by_abs_value(y_min, y):
    for value in (y_min, -y_min):
        m = Limit("y", "min", value).margin(y)
        assert m == pytest.approx((y - value) / y_min, rel=1e-12, abs=1e-12)


@PROPS
@given(value=finite, scale=positive, y=finite)
def test_explicit_scale_replaces_abs_value(value, scale, y):
    assert Limit("y", "max", value, scale).margin(y) == pytest.approx((value - y) / scale, rel=1e-12, abs=1e-9)
    assert Limit("y", "min", value, scale).margin(y) == pytest.approx((y - value) / scale, rel=1e-12, abs=1e-9)


def test_margin_values_by_hand():
    assert Limit("u", "max", 0.2).margin(0.1) == pytest.approx(0.5)
    assert Limit("u", "max", 0.2).margin(0.3) == pytest.approx(-0.5)
    assert Limit("f", "min", 1.0).margin(3.0) == pytest.approx(2.0)
    assert Limit("p", "min", -3.5, scale=3.5).margin(-7.0) == pytest.approx(-1.0)
    assert Limit("z", "max", 0.0, scale=2.0).margin(1.0) == pytest.approx(-0.5)
    np.testing.assert_allclose(Limit("u", "max", 2.0).margin([[0.0, 2.0], [4.0, 1.0]]), [[1.0, 0.0], [-1.0, 0.5]])


def test_limit_of_zero_without_scale_raises():
    with pytest.raises(ConfigError, match=r"limits\[z\]\.scale.*explicit scale.*allowed: a number > 0") as info:
        Limit("z", "max", 0.0)
    assert info.value.key == "limits[z].scale"
    with pytest.raises(ConfigError, match="explicit scale"):
        Limit("z", "min", 0)
    # the same limit with a scale is fine
    assert Limit("z", "max", 0.0, scale=1.0).s == 1.0


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), float("inf")])
def test_scale_must_be_a_positive_number(scale):
    with pytest.raises(ConfigError, match=r"limits\[y\]\.scale.*a number > 0"):
        Limit("y", "max", 1.0, scale)


def test_unknown_kind_names_key_and_allowed():
    with pytest.raises(ConfigError, match=r"limits\[y\]\.kind: 'maximum'.*allowed: max, min") as info:
        Limit("y", "maximum", 1.0)
    assert info.value.allowed == "max, min"


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_limit_value_must_be_finite(value):
    with pytest.raises(ConfigError, match=r"limits\[y\]\.value.*finite"):
        Limit("y", "max", value)


def test_default_scale_reported_in_as_dict():
    assert Limit("p", "min", -3.5).as_dict() == {"qoi": "p", "kind": "min", "value": -3.5, "scale": 3.5}
    assert Limit("p", "min", -3.5, 1.0).as_dict()["scale"] == 1.0


# --------------------------------------------------------------------------------- Envelope


def _two_sided(bound=2.0):
    return Envelope(("a", "b"), (Limit("a", "max", bound), Limit("a", "min", -bound, bound), Limit("b", "min", 1.0)))


def test_margins_shape_and_order_follow_limits():
    env = Envelope(("a", "b"), (Limit("b", "min", 1.0), Limit("a", "max", 2.0)))
    m = env.margins([[1.0, 3.0], [4.0, 0.0]])
    assert m.shape == (2, 2)
    np.testing.assert_allclose(m, [[2.0, 0.5], [-1.0, -1.0]])
    # one row in, one row out
    assert env.margins([1.0, 3.0]).shape == (1, 2)


@PROPS
@given(y=st.lists(st.tuples(finite, finite), min_size=1, max_size=20))
def test_f_hat_is_min_margin_valid_is_its_sign_reward_is_minus_abs(y):
    env = _two_sided()
    y = np.asarray(y, float)
    a, b = y[:, 0], y[:, 1]
    # written independently of the implementation
    expected = np.minimum(np.minimum((2.0 - a) / 2.0, (a + 2.0) / 2.0), (b - 1.0) / 1.0)
    f = env.f_hat(y)
    assert f.shape == (len(y),)
    np.testing.assert_allclose(f, expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(env.valid(y), f >= 0)
    np.testing.assert_array_equal(env.reward(y), -np.abs(f))
    assert np.all(env.reward(y) <= 0)


@PROPS
@given(a=finite, b=finite)
def test_validity_matches_raw_inequalities(a, b):
    env = _two_sided()
    raw = (-2.0 <= a <= 2.0) and b >= 1.0
    assert bool(env.valid([[a, b]])[0]) == raw


def test_boundary_is_valid_with_zero_reward():
    env = _two_sided()
    y = [[2.0, 5.0], [-2.0, 5.0], [0.0, 1.0]]
    np.testing.assert_array_equal(env.f_hat(y), [0.0, 0.0, 0.0])
    assert env.valid(y).all()
    np.testing.assert_array_equal(env.reward(y), [0.0, 0.0, 0.0])


def test_nan_qoi_is_never_valid():
    env = _two_sided()
    y = [[np.nan, 5.0], [0.0, np.nan], [0.0, 5.0]]
    f = env.f_hat(y)
    assert np.isnan(f[:2]).all() and f[2] == pytest.approx(1.0)
    np.testing.assert_array_equal(env.valid(y), [False, False, True])
    # a NaN on a QoI whose other limit is violated still is NaN, not the other margin
    assert np.isnan(env.f_hat([[np.nan, -100.0]])[0])


def test_wrong_number_of_qois_is_refused():
    with pytest.raises(ValueError, match=r"expected 2 QoIs per row \(a, b\), got 3"):
        _two_sided().f_hat([[1.0, 2.0, 3.0]])


def test_envelope_checks_its_limits():
    with pytest.raises(ConfigError, match=r"limits\[c\]\.qoi: 'c' is not a QoI.*allowed: a, b"):
        Envelope(("a", "b"), (Limit("c", "max", 1.0),))
    with pytest.raises(ConfigError, match="at least one limit"):
        Envelope(("a",), ())
    with pytest.raises(ConfigError, match=r"qois: names repeat"):
        Envelope(("a", "a"), (Limit("a", "max", 1.0),))


def test_as_dict_round_trips():
    env = _two_sided(3.0)
    again = Envelope.from_dict(env.as_dict())
    assert again.qois == env.qois
    y = np.random.default_rng(0).normal(0.0, 3.0, size=(100, 2))
    np.testing.assert_array_equal(again.f_hat(y), env.f_hat(y))


def test_from_dict_missing_key_names_it():
    with pytest.raises(ConfigError, match=r"limits: missing"):
        Envelope.from_dict({"qois": ["a"]})
