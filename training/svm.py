"""The classifier: a soft-margin RBF SVM on every run so far, each weighted by how far its label
can be trusted (paper Section I and IV; ``TrainClassifier`` in Algorithm 1, line 19).

The paper says to "weigh the value of training data relative to the likelihood that the
classification of the data point is incorrect" but not how; ours: a run's label flips when the
noise of its QoIs crosses the limit, and that noise scales with the run's tolerance, so the weight
is ``eps_ref / eps`` (a run at the reference tolerance weighs 1, a cheap loose one less).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sklearn.svm import SVC

from mavguard.model import SVMParams


@dataclass(frozen=True)
class SVMConfig:
    C: float = 10.0
    """Soft-margin penalty."""
    gamma: float | str = "scale"
    """RBF width in the normalized space; ``scale`` = 1 / (dim * var(X)) as scikit-learn does."""
    weighting: str = "flip"
    """``"flip"``: weight ``1 - 2 P(label wrong)`` (see `label_flip_prob`), floored at
    ``min_weight``; ``"tolerance"``: ``eps_ref / eps``; ``"none"``: uniform.
    The paper asks for weights by "the likelihood that the classification of the data point is
    incorrect" but gives no formula; ours (``flip``): with QoI noise ``eps * |y|``, the binding
    limit's margin ``m`` has noise ``sigma_m = eps * |y| / s``, so the label is wrong with
    probability ``Phi(-|m_obs| / sigma_m)``; ``1 - 2P`` is the expected agreement of the observed
    and the true label (1: surely right, 0: a coin flip)."""
    min_weight: float = 0.05
    """Floor of the ``flip`` weight (a run is never ignored entirely)."""


def label_flip_prob(envelope, qois: np.ndarray, eps: np.ndarray) -> np.ndarray:
    """``P(label wrong) ~ Phi(-|m| / sigma_m)`` of each run from its observed QoIs, shape (n,).

    ``m`` is the binding (least) normalized margin, ``sigma_m = eps * |y| / s`` its noise (the
    simulator's noise is ``eps * |y|`` on each QoI, Section VII.A). Runs with a NaN QoI: 0.
    """
    from scipy.special import ndtr

    y = np.atleast_2d(np.asarray(qois, float))
    m = envelope.margins(y)
    ok = ~np.isnan(m).any(axis=1)
    p = np.zeros(len(y))
    if not ok.any():
        return p
    mo = m[ok]
    j = np.argmin(mo, axis=1)
    lim_idx = np.asarray(envelope._index)[j]
    scale = np.array([lim.s for lim in envelope.limits])[j]
    yb = y[ok][np.arange(len(j)), lim_idx]
    sigma = np.asarray(eps, float)[ok] * np.abs(yb) / scale
    z = np.abs(mo[np.arange(len(j)), j]) / np.maximum(sigma, 1e-300)
    p[ok] = ndtr(-z)
    return p


def fit_svm(x_unit: np.ndarray, valid: np.ndarray, eps: np.ndarray, eps_ref: float, config: SVMConfig = SVMConfig(),
            p_wrong: np.ndarray | None = None):
    """Fit the SVM; labels +1 (valid) / -1 (invalid). Returns a fitted ``SVC`` or ``None`` while
    only one class has been seen (no boundary to learn yet). ``p_wrong`` (from `label_flip_prob`)
    is needed by the ``flip`` weighting; without it that weighting falls back to ``tolerance``."""
    y = np.where(np.asarray(valid, bool), 1, -1)
    if len(np.unique(y)) < 2:
        return None
    w = None
    mode = config.weighting
    if mode == "flip" and p_wrong is None:
        mode = "tolerance"
    if mode == "flip":
        w = np.maximum(1.0 - 2.0 * np.asarray(p_wrong, float), config.min_weight)
        w = w / w.mean()
    elif mode == "tolerance":
        w = eps_ref / np.asarray(eps, float)
        w = w / w.mean()
    svc = SVC(kernel="rbf", C=config.C, gamma=config.gamma)
    svc.fit(x_unit, y, sample_weight=w)
    return svc


class ConstantClassifier:
    """Stands in for the SVM while one class only has been seen: everything is that class."""

    def __init__(self, label: int):
        self.label = label

    def decision_function(self, x):
        return np.full(len(np.atleast_2d(x)), float(self.label))


def svm_params(svc, x_unit, valid) -> SVMParams:
    """The SVM as model-file parameters (a constant classifier becomes a one-vector SVM)."""
    if isinstance(svc, ConstantClassifier) or svc is None:
        lab = 1.0 if (svc.label if svc is not None else (np.mean(valid) >= 0.5)) > 0 else -1.0
        return SVMParams(np.zeros((1, np.atleast_2d(x_unit).shape[1])), np.zeros(1), lab, 1.0)
    return SVMParams.from_sklearn(svc)
