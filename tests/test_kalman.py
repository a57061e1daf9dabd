"""mavguard's numpy Kalman filter is filterpy's, bit for bit: the same states and covariances after
every step of a seeded sequence of predicts and updates (filterpy stays in the ``train`` extra for
training/fig15.py; without it these tests are skipped)."""

from __future__ import annotations

import numpy as np
import pytest

from mavguard.kalman import KalmanFilter, q_discrete_white_noise_2

filterpy_kalman = pytest.importorskip("filterpy.kalman")
filterpy_common = pytest.importorskip("filterpy.common")


def _pair(dim_x, dim_z, h, r, x0, p0):
    ours, theirs = KalmanFilter(dim_x, dim_z), filterpy_kalman.KalmanFilter(dim_x=dim_x, dim_z=dim_z)
    for kf in (ours, theirs):
        kf.H, kf.R, kf.x, kf.P = h.copy(), r.copy(), x0.copy(), p0.copy()
    return ours, theirs


@pytest.mark.parametrize("dt, var", [(0.01, 50.0), (0.004, 1e-3), (0.1, 1234.5), (1.0, 1.0), (0.0173, 7.7)])
def test_the_process_noise_is_filterpys(dt, var):
    got = q_discrete_white_noise_2(dt, var)
    want = filterpy_common.Q_discrete_white_noise(2, dt=dt, var=var)
    assert got.dtype == want.dtype and np.array_equal(got, want)


def test_the_attitude_filter_steps_as_filterpys():
    """The estimator's shape: six states, block-diagonal per axis, the three angles measured; a
    few distinct intervals, each a few hundred steps, with jumps in the measurements."""
    rng = np.random.default_rng(14)
    h = np.zeros((3, 6))
    h[[0, 1, 2], [0, 2, 4]] = 1.0
    p0 = np.diag([4e-6, 1.0, 4e-6, 1.0, 4e-6, 1.0])
    x0 = np.zeros((6, 1))
    x0[[0, 2, 4], 0] = [0.1, -0.2, 3.0]
    ours, theirs = _pair(6, 3, h, np.eye(3) * 0.002 ** 2, x0, p0)
    compared = 0
    for k in range(3000):
        dt = float(rng.choice([0.004, 0.01, 0.02, 0.0333, 0.1]))
        f = np.kron(np.eye(3), np.array([[1.0, dt], [0.0, 1.0]]))
        q = np.kron(np.eye(3), q_discrete_white_noise_2(dt, 50.0))
        ours.predict(F=f, Q=q)
        theirs.predict(F=f, Q=q)
        assert np.array_equal(ours.x, theirs.x) and np.array_equal(ours.P, theirs.P), f"predict {k}"
        z = theirs.x[[0, 2, 4]] + rng.normal(0.0, 0.002 if k % 97 else 0.5, (3, 1))
        ours.update(z)
        theirs.update(z)
        assert np.array_equal(ours.x, theirs.x) and np.array_equal(ours.P, theirs.P), f"update {k}"
        compared += 1
        if k % 50 == 0:  # as the estimator does: symmetrised covariance, wrapped yaw
            for kf in (ours, theirs):
                kf.P = 0.5 * (kf.P + kf.P.T)
                kf.x[4, 0] = (kf.x[4, 0] + np.pi) % (2 * np.pi) - np.pi
    assert compared == 3000
    assert not np.array_equal(ours.P, p0)  # the filter moved


def test_a_dense_filter_steps_as_filterpys():
    """A general (dense) model, so that no product is trivial."""
    rng = np.random.default_rng(13)
    dim_x, dim_z = 4, 2
    a = rng.normal(size=(dim_x, dim_x))
    f = np.eye(dim_x) + 0.05 * a
    b = rng.normal(size=(dim_x, dim_x))
    q = 0.01 * b @ b.T
    h = rng.normal(size=(dim_z, dim_x))
    c = rng.normal(size=(dim_z, dim_z))
    r = 0.1 * c @ c.T + 0.01 * np.eye(dim_z)
    ours, theirs = _pair(dim_x, dim_z, h, r, rng.normal(size=(dim_x, 1)), np.eye(dim_x))
    for k in range(500):
        ours.predict(F=f, Q=q)
        theirs.predict(F=f, Q=q)
        z = rng.normal(size=(dim_z, 1))
        ours.update(z)
        theirs.update(z)
        assert np.array_equal(ours.x, theirs.x) and np.array_equal(ours.P, theirs.P), f"step {k}"
