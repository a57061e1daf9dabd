"""The attitude Kalman filter: tracks rates from angles alone, wraps yaw, keeps P symmetric PSD."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavguard.config import EstimatorConfig
from mavguard.estimator import AttitudeEstimator


def test_recovers_constant_euler_rates_from_noisy_angles():
    rng = np.random.default_rng(0)
    est = AttitudeEstimator(EstimatorConfig(angle_noise_rad=0.002))
    rates = np.array([0.3, -0.2, 0.5])
    dt = 0.01
    for k in range(300):
        angles = np.array([0.1, 0.05, 3.0]) + rates * k * dt + rng.normal(0, 0.002, 3)
        angles[2] = (angles[2] + np.pi) % (2 * np.pi) - np.pi  # yaw crosses +pi and wraps
        est.step(angles, None if k == 0 else dt)
    np.testing.assert_allclose(est.rates, rates, atol=0.05)
    assert -np.pi <= est.angles[2] < np.pi


def test_a_gap_restarts_the_filter():
    est = AttitudeEstimator(EstimatorConfig(max_gap_s=0.2))
    est.step([0.0, 0.0, 0.0], None)
    for _ in range(50):
        est.step([0.0, 0.0, 0.0], 0.01)
    assert est.covariance[1, 1] < 1.0
    est.step([0.2, 0.0, 0.0], 1.0)  # one second later: restarted, not a 0.2 rad/s jump
    np.testing.assert_allclose(est.angles, [0.2, 0.0, 0.0])
    np.testing.assert_array_equal(est.rates, [0.0, 0.0, 0.0])
    assert est.covariance[1, 1] == pytest.approx(EstimatorConfig().initial_rate_std_rad_s ** 2)


def test_non_finite_angles_are_refused():
    with pytest.raises(ValueError, match="finite"):
        AttitudeEstimator().step([np.nan, 0, 0], 0.01)


@settings(max_examples=50, deadline=None)
@given(steps=st.lists(st.tuples(st.floats(1e-4, 0.4), st.floats(-3.1, 3.1), st.floats(-1.0, 1.0)),
                      min_size=1, max_size=40),
       noise=st.floats(1e-4, 0.1), accel=st.floats(0.01, 1000.0))
def test_covariance_stays_symmetric_positive_semidefinite(steps, noise, accel):
    est = AttitudeEstimator(EstimatorConfig(angle_noise_rad=noise, accel_psd_rad2_s3=accel))
    est.step([0.0, 0.0, 0.0], None)
    for dt, yaw, roll in steps:
        est.step([roll, -roll / 2, yaw], dt)
        p = est.covariance
        assert np.array_equal(p, p.T)
        assert np.linalg.eigvalsh(p).min() >= -1e-12 * max(1.0, np.abs(p).max())
