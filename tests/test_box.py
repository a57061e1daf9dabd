"""Input boxes and the map to and from [-1, 1]^n."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavguard.box import InputBox
from mavguard.errors import ConfigError

PROPS = settings(max_examples=200, deadline=None, derandomize=True, database=None)


@st.composite
def boxes(draw, max_dim=6):
    n = draw(st.integers(min_value=1, max_value=max_dim))
    lower, upper = [], []
    for _ in range(n):
        lo = draw(st.floats(min_value=-1e3, max_value=1e3))
        width = draw(st.floats(min_value=1e-3, max_value=1e3))
        lower.append(lo)
        upper.append(lo + width)
    return InputBox(tuple(f"x{i}" for i in range(n)), tuple(lower), tuple(upper))


@st.composite
def box_and_points(draw):
    box = draw(boxes())
    rows = draw(st.integers(min_value=1, max_value=10))
    fracs = draw(st.lists(st.floats(min_value=0.0, max_value=1.0), min_size=rows * box.dim, max_size=rows * box.dim))
    f = np.asarray(fracs).reshape(rows, box.dim)
    return box, box.lo + f * (box.hi - box.lo)


@PROPS
@given(data=box_and_points())
def test_physical_to_unit_and_back(data):
    box, a = data
    x = box.to_unit(a)
    assert x.shape == a.shape
    assert np.all(np.abs(x) <= 1.0 + 1e-9)
    np.testing.assert_allclose(box.from_unit(x), a, rtol=1e-9, atol=1e-9 * np.max(box.hi - box.lo))
    assert box.contains(a, tol=1e-9).all()


@PROPS
@given(box=boxes(), x=st.lists(st.floats(min_value=-3.0, max_value=3.0), min_size=6, max_size=6))
def test_unit_to_physical_and_back(box, x):
    x = np.asarray(x[: box.dim])
    np.testing.assert_allclose(box.to_unit(box.from_unit(x)), x, rtol=1e-9, atol=1e-6)


@PROPS
@given(box=boxes(max_dim=4))
def test_corners_map_to_plus_minus_one(box):
    for signs in itertools.product((-1.0, 1.0), repeat=box.dim):
        corner = np.where(np.asarray(signs) > 0, box.hi, box.lo)
        np.testing.assert_allclose(box.to_unit(corner), signs, atol=1e-9)
        np.testing.assert_allclose(box.from_unit(np.asarray(signs)), corner, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(box.from_unit(np.zeros(box.dim)), (box.lo + box.hi) / 2, rtol=1e-12, atol=1e-9)


def test_to_unit_by_hand():
    box = InputBox(("E1", "E2"), (1.0, -4.0), (10.0, 8.0))
    np.testing.assert_allclose(box.to_unit([[1.0, -4.0], [10.0, 8.0], [5.5, 2.0]]), [[-1, -1], [1, 1], [0, 0]])
    assert box.dim == 2


def test_contains():
    box = InputBox(("a", "b"), (0.0, 0.0), (10.0, 1.0))
    inside = [[0.0, 0.0], [10.0, 1.0], [5.0, 0.5]]
    outside = [[-0.01, 0.5], [5.0, 1.001], [11.0, 2.0]]
    np.testing.assert_array_equal(box.contains(inside), [True, True, True])
    np.testing.assert_array_equal(box.contains(outside), [False, False, False])
    # tolerance is on the unit scale: 1.001 is 0.002 outside in unit terms
    assert box.contains([[5.0, 1.001]], tol=0.01).all()
    assert box.contains([5.0, 0.5]).shape == (1,)


def test_uniform_is_seeded_inside_and_fills_the_box():
    box = InputBox(("a", "b", "c"), (-3.0, 0.0, 100.0), (3.0, 1.0, 200.0))
    a = box.uniform(5000, np.random.default_rng(11))
    assert a.shape == (5000, 3)
    assert box.contains(a).all()
    np.testing.assert_array_equal(a, box.uniform(5000, np.random.default_rng(11)))
    assert not np.array_equal(a, box.uniform(5000, np.random.default_rng(12)))
    # uniform: the mean of the unit coordinates is 0 and their variance 1/3, within 5 standard errors
    x = box.to_unit(a)
    se_mean = np.sqrt(1 / 3 / len(x))
    assert np.all(np.abs(x.mean(0)) < 5 * se_mean)
    assert np.all(np.abs(x.var(0) - 1 / 3) < 0.02)


@pytest.mark.parametrize("lower, upper, match", [
    ((1.0,), (1.0,), r"bounds\.a: \[1\.0, 1\.0\] is not an interval"),
    ((2.0,), (1.0,), r"bounds\.a.*finite lower < upper"),
    ((float("nan"),), (1.0,), r"bounds\.a"),
    ((0.0,), (float("inf"),), r"bounds\.a"),
])
def test_bad_bounds_name_the_dimension(lower, upper, match):
    with pytest.raises(ConfigError, match=match):
        InputBox(("a",), lower, upper)


def test_mismatched_lengths_and_empty_box():
    with pytest.raises(ConfigError, match=r"bounds: 2 names but 1 lower and 2 upper"):
        InputBox(("a", "b"), (0.0,), (1.0, 1.0))
    with pytest.raises(ConfigError, match="at least one dimension"):
        InputBox((), (), ())


def test_as_dict_round_trips():
    box = InputBox(("phi", "theta"), (-1.0, -2.0), (1.0, 2.0))
    assert InputBox.from_dict(box.as_dict()) == box


def test_the_compiled_unit_map_is_the_box_map_to_the_bit():
    """The selector's compiled loops repeat `unit_coordinates` (numba cannot call it); the critic's
    inputs must not depend on which copy made them."""
    from mavguard import loops
    from mavguard.box import unit_coordinates

    box = InputBox(("phi", "psi", "p"), (-np.pi / 3, -np.pi, -4.0), (np.pi / 3, np.pi, 4.0))
    a = box.uniform(500, np.random.default_rng(5)) * 1.1
    want = unit_coordinates(a, box.lo, box.hi - box.lo)
    np.testing.assert_array_equal(box.to_unit(a), want)
    np.testing.assert_array_equal(loops.to_unit(a, box.lo, box.hi - box.lo), want)
