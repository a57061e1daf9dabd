"""Euler angles and rates <-> body rates (DESIGN.md "Benchmark problems"), and the gimbal-lock error."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavguard.errors import SingularAttitudeError
from mavguard.kinematics import GIMBAL_MARGIN_RAD, body_to_euler_rates, euler_rates_to_body, wrap_pi

PROPS = settings(max_examples=300, deadline=None, derandomize=True, database=None)

roll = st.floats(min_value=-math.pi, max_value=math.pi)
# away from gimbal lock: |theta| <= pi/2 - 0.05 keeps 1/cos(theta) below ~20
pitch = st.floats(min_value=-math.pi / 2 + 0.05, max_value=math.pi / 2 - 0.05)
rate = st.floats(min_value=-10.0, max_value=10.0)


def _forward_by_hand(phi, theta, phi_dot, theta_dot, psi_dot):
    """The paper's formulas, written out again, scalar by scalar."""
    p = phi_dot - psi_dot * math.sin(theta)
    q = theta_dot * math.cos(phi) + psi_dot * math.cos(theta) * math.sin(phi)
    r = -theta_dot * math.sin(phi) + psi_dot * math.cos(theta) * math.cos(phi)
    return p, q, r


@PROPS
@given(phi=roll, theta=pitch, phi_dot=rate, theta_dot=rate, psi_dot=rate)
def test_forward_map_matches_the_paper(phi, theta, phi_dot, theta_dot, psi_dot):
    got = euler_rates_to_body(phi, theta, phi_dot, theta_dot, psi_dot)
    np.testing.assert_allclose(got, _forward_by_hand(phi, theta, phi_dot, theta_dot, psi_dot), rtol=1e-12, atol=1e-12)


@PROPS
@given(phi=roll, theta=pitch, p=rate, q=rate, r=rate)
def test_body_to_euler_to_body_round_trips(phi, theta, p, q, r):
    euler = body_to_euler_rates(phi, theta, p, q, r)
    back = euler_rates_to_body(phi, theta, *euler)
    np.testing.assert_allclose(back, (p, q, r), rtol=1e-9, atol=1e-9)


@PROPS
@given(phi=roll, theta=pitch, phi_dot=rate, theta_dot=rate, psi_dot=rate)
def test_euler_to_body_to_euler_round_trips(phi, theta, phi_dot, theta_dot, psi_dot):
    body = euler_rates_to_body(phi, theta, phi_dot, theta_dot, psi_dot)
    back = body_to_euler_rates(phi, theta, *body)
    np.testing.assert_allclose(back, (phi_dot, theta_dot, psi_dot), rtol=1e-9, atol=1e-9)


@PROPS
@given(phi=roll, theta=pitch, phi_dot=rate, theta_dot=rate, psi_dot=rate)
def test_body_rate_magnitude_of_yaw_and_pitch_parts_is_preserved(phi, theta, phi_dot, theta_dot, psi_dot):
    # q^2 + r^2 = theta_dot^2 + (psi_dot cos theta)^2: a rotation by phi (independent consistency check)
    _, q, r = euler_rates_to_body(phi, theta, phi_dot, theta_dot, psi_dot)
    assert q**2 + r**2 == pytest.approx(theta_dot**2 + (psi_dot * math.cos(theta)) ** 2, rel=1e-9, abs=1e-9)


def test_vectorized_round_trip():
    rng = np.random.default_rng(7)
    n = 1000
    phi, theta = rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.4, 1.4, n)
    rates = rng.uniform(-5, 5, (3, n))
    body = euler_rates_to_body(phi, theta, *rates)
    assert all(np.shape(b) == (n,) for b in body)
    np.testing.assert_allclose(body_to_euler_rates(phi, theta, *body), rates, rtol=1e-9, atol=1e-9)


def test_level_attitude_is_identity():
    np.testing.assert_allclose(euler_rates_to_body(0.0, 0.0, 0.1, -0.2, 0.3), (0.1, -0.2, 0.3))
    np.testing.assert_allclose(body_to_euler_rates(0.0, 0.0, 0.1, -0.2, 0.3), (0.1, -0.2, 0.3))


@PROPS
@given(sign=st.sampled_from([-1.0, 1.0]), offset=st.floats(min_value=0.0, max_value=0.999 * GIMBAL_MARGIN_RAD),
       phi=roll, p=rate, q=rate, r=rate)
def test_gimbal_lock_raises_named_error(sign, offset, phi, p, q, r):
    theta = sign * (math.pi / 2 - offset)
    with pytest.raises(SingularAttitudeError, match=r"within 0\.001 rad of ±pi/2.*gimbal lock") as info:
        body_to_euler_rates(phi, theta, p, q, r)
    assert info.value.theta_rad == pytest.approx(theta)
    assert info.value.margin_rad == GIMBAL_MARGIN_RAD


def test_gimbal_lock_in_a_batch_names_the_bad_pitch():
    theta = np.array([0.0, 0.3, -math.pi / 2, 0.2])
    with pytest.raises(SingularAttitudeError, match=r"pitch -1\.570796 rad") as info:
        body_to_euler_rates(np.zeros(4), theta, np.ones(4), np.ones(4), np.ones(4))
    assert info.value.theta_rad == pytest.approx(-math.pi / 2)


def test_just_outside_the_margin_is_finite_and_margin_is_adjustable():
    theta = math.pi / 2 - 2 * GIMBAL_MARGIN_RAD
    out = body_to_euler_rates(0.1, theta, 0.5, 0.5, 0.5)
    assert np.all(np.isfinite(out))
    with pytest.raises(SingularAttitudeError, match=r"within 0\.01 rad"):
        body_to_euler_rates(0.1, theta, 0.5, 0.5, 0.5, margin_rad=0.01)


def test_singular_attitude_error_is_a_value_error():
    with pytest.raises(ValueError):
        body_to_euler_rates(0.0, math.pi / 2, 1.0, 1.0, 1.0)


@PROPS
@given(angle=st.floats(min_value=-1e4, max_value=1e4))
def test_wrap_pi_range_and_equivalence(angle):
    w = float(wrap_pi(angle))
    assert -math.pi <= w < math.pi
    # the same direction
    assert math.cos(w) == pytest.approx(math.cos(angle), abs=1e-9)
    assert math.sin(w) == pytest.approx(math.sin(angle), abs=1e-9)


def test_wrap_pi_edges():
    np.testing.assert_array_equal(wrap_pi([0.0, math.pi, -math.pi]), [0.0, -math.pi, -math.pi])
    assert float(wrap_pi(3 * math.pi / 2)) == pytest.approx(-math.pi / 2)
    assert float(wrap_pi(-3 * math.pi / 2)) == pytest.approx(math.pi / 2)
    # one ulp below -pi wraps to just below +pi in exact arithmetic; it must stay in [-pi, pi)
    below = float(np.nextafter(-math.pi, -math.inf))
    w = float(wrap_pi(below))
    assert -math.pi <= w < math.pi


def test_the_scalar_path_agrees_with_the_array_path():
    """The daemon calls these with plain floats (math); everything else with arrays (numpy)."""
    rng = np.random.default_rng(4)
    for phi, theta, x, y, z in rng.uniform(-1.4, 1.4, size=(200, 5)):
        got = body_to_euler_rates(float(phi), float(theta), float(x), float(y), float(z))
        want = body_to_euler_rates(np.array([phi]), np.array([theta]), np.array([x]), np.array([y]), np.array([z]))
        np.testing.assert_allclose(got, np.ravel(want), rtol=1e-12, atol=1e-12)
        got = euler_rates_to_body(float(phi), float(theta), float(x), float(y), float(z))
        want = euler_rates_to_body(np.array([phi]), np.array([theta]), x, y, z)
        np.testing.assert_allclose(got, np.ravel(want), rtol=1e-12, atol=1e-12)
        assert all(isinstance(v, float) for v in got)
    with pytest.raises(SingularAttitudeError):
        body_to_euler_rates(0.1, math.pi / 2, 0.1, 0.2, 0.3)
