"""The classifier the model file ships: an SVM that learns from every QoI of every run.

The paper's SVM (``paper``: `training.svm.fit_svm` on the runs' go/no-go labels) uses one bit of
each run. The QoI critic (`training.trainer.qoi_critic`) regresses every QoI's value, and the sign
of ``f_hat`` of its estimate is a far better classifier where the QoIs are smooth (quadrotor@300:
about 1 % against the label SVM's 11-13 %). The daemon loads an SVM, so ``regression`` (ours)
fits one to what the regression knows:

1. label a large uniform pool by the regression's ``f_hat``; keep ``near`` points within ``band``
   of its boundary and ``uniform`` points anywhere (the far ones only fix the sides);
2. give each input dimension a kernel scale from the regression's sensitivity: the RMS of
   ``d f_hat / d x_d`` at the near points, relative to the largest (an ARD RBF kernel; the
   quadrotor's yaw and roll angle do not enter its limits, and an isotropic kernel spends its
   support vectors on them: 4.5 % where the scaled one reaches 1.3-1.6 %);
3. fit the RBF SVM to those labels for each ``gamma`` in ``gammas`` and keep the one that agrees
   best with the regression on a fresh uniform validation set.

Whether the regression is to be trusted at all is decided by the runs: `choose` compares the
held-out (K-fold) agreement of the regression's sign and of the label SVM with the observed labels,
each run weighted by how sure its own label is (``1 - 2 P(label wrong)``), and ships the label SVM
where the regression does worse (nonconvex's ``tan`` poles, where an MLP of the QoI is 80 % off).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from sklearn.svm import SVC

from mavguard.model import SVMParams

CLASSIFIERS = ("regression", "paper")
"""``regression``: the SVM fitted to the QoI regression's labels where it beats the label SVM on
held-out runs (ours, the default); ``paper``: the label-only SVM of Algorithm 1, line 19."""
DEFAULT_CLASSIFIER = "regression"


@dataclass(frozen=True)
class RegressionSVMConfig:
    """How the shipped SVM is fitted to the regression (module docstring, steps 1-3)."""

    pool: int = 100_000
    """Uniform inputs labelled by the regression."""
    band: float = 0.1
    """``|f_hat|`` below which a pool point counts as near the boundary."""
    near: int = 6000
    uniform: int = 2000
    gammas: tuple = (2.0, 8.0, 32.0)
    """RBF widths tried (in the scaled unit box); quadrotor@300 random runs, 6000 + 2000 points,
    C 1e3: gamma 1 2.8 %, 4 1.7 %, 8 1.3 %, 16 1.6 %, 32 1.6 % misclassified."""
    C: float = 1e3
    scale_floor: float = 0.05
    """Least kernel scale of a dimension (relative to the most sensitive one)."""
    validation: int = 5000
    """Uniform inputs on which each gamma's agreement with the regression is measured."""


@dataclass
class ScaledSVC:
    """A fitted ``SVC`` on inputs multiplied by ``scale``; ``decision_function`` takes unit inputs."""

    svc: SVC
    scale: np.ndarray
    agreement: float = float("nan")
    """Share of the validation inputs on which it agrees with the regression."""

    def decision_function(self, x_unit) -> np.ndarray:
        return self.svc.decision_function(np.atleast_2d(np.asarray(x_unit, float)) * self.scale)

    # scikit-learn's fitted attributes, in the unit space (support vectors unscaled, as the model file holds them)
    @property
    def support_vectors_(self) -> np.ndarray:
        return np.array(self.svc.support_vectors_, float) / self.scale

    @property
    def dual_coef_(self) -> np.ndarray:
        return self.svc.dual_coef_

    @property
    def intercept_(self) -> np.ndarray:
        return self.svc.intercept_

    @property
    def _gamma(self) -> float:
        return self.svc._gamma

    def predict(self, x_unit) -> np.ndarray:
        return self.svc.predict(np.atleast_2d(np.asarray(x_unit, float)) * self.scale)

    def params(self) -> SVMParams:
        return SVMParams.from_sklearn(self.svc, self.scale)  # support vectors: ``support_vectors_``


def sensitivity_scale(f: Callable[[np.ndarray], np.ndarray], x_near: np.ndarray, floor: float, h: float = 1e-3) -> np.ndarray:
    """Per-dimension kernel scale: RMS of the central difference ``d f / d x_d`` at ``x_near``,
    divided by the largest, floored at ``floor``."""
    dim = x_near.shape[1]
    g = np.empty((len(x_near), dim))
    for d in range(dim):
        e = np.zeros(dim)
        e[d] = h
        g[:, d] = (f(x_near + e) - f(x_near - e)) / (2 * h)
    g = np.nan_to_num(g, nan=0.0, posinf=0.0, neginf=0.0)
    rms = np.sqrt(np.mean(g * g, axis=0))
    if not np.any(rms > 0):
        return np.ones(dim)
    return np.maximum(rms / rms.max(), floor)


def fit_to_regression(f: Callable[[np.ndarray], np.ndarray], dim: int, rng: np.random.Generator,
                      config: RegressionSVMConfig = RegressionSVMConfig()) -> ScaledSVC | None:
    """The SVM fitted to the labels of ``f`` (unit inputs -> estimated ``f_hat``), or ``None`` when
    the regression sees one class only (nothing to fit)."""
    pool = rng.uniform(-1.0, 1.0, size=(config.pool, dim))
    fp = np.nan_to_num(f(pool), nan=-1.0)
    near = pool[np.abs(fp) < config.band][: config.near]
    x = np.vstack([near, pool[-config.uniform:]])
    y = np.where(np.concatenate([fp[np.abs(fp) < config.band][: config.near], fp[-config.uniform:]]) >= 0, 1, -1)
    if len(np.unique(y)) < 2:
        return None
    scale = sensitivity_scale(f, near if len(near) >= 10 else x, config.scale_floor)
    val = rng.uniform(-1.0, 1.0, size=(config.validation, dim))
    y_val = np.nan_to_num(f(val), nan=-1.0) >= 0
    best = None
    for gamma in config.gammas:
        svc = SVC(kernel="rbf", C=config.C, gamma=gamma, cache_size=500).fit(x * scale, y)
        agree = float(np.mean((svc.decision_function(val * scale) >= 0) == y_val))
        if best is None or agree > best.agreement:
            best = ScaledSVC(svc, scale, agree)
    return best


def heldout_agreement(pred_valid: np.ndarray, observed_valid: np.ndarray, weight: np.ndarray) -> float:
    """Weighted share of runs whose held-out prediction matches the observed label."""
    w = np.asarray(weight, float)
    ok = np.asarray(pred_valid, bool) == np.asarray(observed_valid, bool)
    return float(np.sum(w * ok) / max(np.sum(w), 1e-300))
