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
    weight_by_tolerance: bool = True
    """Weight each run by ``eps_ref / eps`` (noisier runs count less)."""


def fit_svm(x_unit: np.ndarray, valid: np.ndarray, eps: np.ndarray, eps_ref: float, config: SVMConfig = SVMConfig()):
    """Fit the SVM; labels +1 (valid) / -1 (invalid). Returns a fitted ``SVC`` or ``None`` while
    only one class has been seen (no boundary to learn yet)."""
    y = np.where(np.asarray(valid, bool), 1, -1)
    if len(np.unique(y)) < 2:
        return None
    w = None
    if config.weight_by_tolerance:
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
