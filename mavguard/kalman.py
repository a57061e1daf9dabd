"""A linear Kalman filter in numpy: filterpy's ``KalmanFilter`` arithmetic, only what the attitude
estimator uses, without filterpy (whose requirements bring scipy and matplotlib to the companion
computer).

Every product is the ``np.dot`` filterpy computes, in its order, so the states and covariances are
bit for bit filterpy's on the same machine (``tests/test_kalman.py`` checks it against filterpy
where it is installed). What filterpy also does and this leaves out: the fading-memory factor
(``alpha_sq`` is 1, and ``1.0 * M`` is ``M``), the control input, the saved priors/posteriors and
likelihoods. The state is a column ``(dim_x, 1)``, as filterpy's.

- predict: ``x = F x``; ``P = F P F^T + Q``
- update: ``y = z - H x``; ``S = H P H^T + R``; ``K = P H^T S^-1``; ``x = x + K y``;
  ``P = (I - K H) P (I - K H)^T + K R K^T`` (Joseph form)
"""

from __future__ import annotations

import numpy as np

_dot = np.dot


def q_discrete_white_noise_2(dt: float, var: float) -> np.ndarray:
    """filterpy's ``Q_discrete_white_noise(2, dt, var)``: a constant-rate state ``[angle, rate]``
    driven by white acceleration of variance ``var``, the same expressions in the same order."""
    q = np.array([[.25 * dt ** 4, .5 * dt ** 3],
                  [.5 * dt ** 3, dt ** 2]])
    return q * var


class KalmanFilter:
    """``x``, ``P``, ``H``, ``R`` as attributes (filterpy's names); ``predict(F, Q)``, ``update(z)``."""

    def __init__(self, dim_x: int, dim_z: int):
        self.x = np.zeros((dim_x, 1))
        self.P = np.eye(dim_x)
        self.H = np.zeros((dim_z, dim_x))
        self.R = np.eye(dim_z)
        self._I = np.eye(dim_x)

    def predict(self, F: np.ndarray, Q: np.ndarray) -> None:
        self.x = _dot(F, self.x)
        self.P = _dot(_dot(F, self.P), F.T) + Q

    def update(self, z: np.ndarray) -> None:
        """``z`` a column ``(dim_z, 1)``."""
        H, R = self.H, self.R
        y = z - _dot(H, self.x)
        pht = _dot(self.P, H.T)
        s = _dot(H, pht) + R
        k = _dot(pht, np.linalg.inv(s))
        self.x = self.x + _dot(k, y)
        i_kh = self._I - _dot(k, H)
        self.P = _dot(_dot(i_kh, self.P), i_kh.T) + _dot(_dot(k, R), k.T)
