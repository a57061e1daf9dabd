"""Gaussian-process kernels of the QoI regressions (`training.classifier`), on the unit box.

``qoi_kernel``: constant * ARD RBF + a small white term, one smoothness per input and every
interaction between inputs. ``additive_kernel`` (ours): a sum of one-input RBFs, each with its own
amplitude and length scale, + the same white term: the QoI as a sum of one-input effects. Where a
QoI is one (bar10's ``u = sum(l_i / E_i)``: ten steep-to-flat curves), the ARD RBF must learn it
as a ten-dimensional surface from a few hundred runs and takes what it misses as noise; the sum
learns ten curves, each from every run. 300 random bar10 runs at sigma0, seeds 0 / 1: the sign of
the ARD GP misclassifies 10.9 / 10.9 % of the test set, the additive GP 4.6 / 4.1 % (a least-squares
fit of the true ``1/E_i`` features, knowing the form, 1.1 %). Where the QoI is not a sum (multimodal's
product, the quadrotor's ``p``) it is the worse model, and `training.classifier.choose_source`
takes it only where it is clearly better held out.
"""

from __future__ import annotations

import numpy as np
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Hyperparameter, Kernel, StationaryKernelMixin, WhiteKernel


def qoi_kernel(dim: int, min_length: float = 1e-2):
    """constant * ARD RBF on the unit box (length scales from ``min_length`` to 100) plus a small
    white term (at most 0.1 of the standardized variance)."""
    return ConstantKernel(1.0, (1e-3, 1e3)) * RBF(np.ones(dim), (min_length, 1e2)) + WhiteKernel(1e-4, (1e-8, 1e-1))


def additive_kernel(dim: int, min_length: float = 1e-2):
    """`AdditiveRBF` over the ``dim`` inputs (each amplitude from 1e-4 to 100 of the standardized
    variance, starting at ``1 / dim``; length scales as `qoi_kernel`'s) plus `qoi_kernel`'s white term."""
    return AdditiveRBF(np.full(dim, 1.0 / dim), np.ones(dim), (1e-4, 1e2), (min_length, 1e2)) + WhiteKernel(1e-4, (1e-8, 1e-1))


class AdditiveRBF(StationaryKernelMixin, Kernel):
    """``k(x, x') = sum_i a_i exp(-(x_i - x'_i)^2 / (2 l_i^2))``: one RBF per input, its amplitude
    ``a_i`` and length scale ``l_i`` hyper-parameters (fitted on the log scale, as scikit-learn's)."""

    def __init__(self, amplitude=1.0, length_scale=1.0, amplitude_bounds=(1e-4, 1e2), length_scale_bounds=(1e-2, 1e2)):
        self.amplitude = amplitude
        self.length_scale = length_scale
        self.amplitude_bounds = amplitude_bounds
        self.length_scale_bounds = length_scale_bounds

    @property
    def hyperparameter_amplitude(self):
        return Hyperparameter("amplitude", "numeric", self.amplitude_bounds, np.size(self.amplitude))

    @property
    def hyperparameter_length_scale(self):
        return Hyperparameter("length_scale", "numeric", self.length_scale_bounds, np.size(self.length_scale))

    def _per_input(self, dim: int) -> tuple[np.ndarray, np.ndarray]:
        return (np.broadcast_to(np.atleast_1d(np.asarray(self.amplitude, float)), (dim,)),
                np.broadcast_to(np.atleast_1d(np.asarray(self.length_scale, float)), (dim,)))

    def __call__(self, X, Y=None, eval_gradient=False):
        X = np.atleast_2d(np.asarray(X, float))
        a, length = self._per_input(X.shape[1])
        x = X / length
        if Y is None:
            d2 = (x[:, None, :] - x[None, :, :]) ** 2  # (n, n, dim)
            E = np.exp(-0.5 * d2)
            K = E @ a
            if not eval_gradient:
                return K
            grads = []  # d K / d log(theta), scikit-learn's convention
            if not self.hyperparameter_amplitude.fixed:
                grads.append(E * a)
            if not self.hyperparameter_length_scale.fixed:
                grads.append(E * d2 * a)
            return K, (np.concatenate(grads, axis=2) if grads else np.empty((len(X), len(X), 0)))
        if eval_gradient:
            raise ValueError("Gradient can only be evaluated when Y is None.")
        y = np.atleast_2d(np.asarray(Y, float)) / length
        K = np.zeros((len(x), len(y)))
        for i in range(x.shape[1]):  # one input at a time: no (n, m, dim) array for a long Y
            K += a[i] * np.exp(-0.5 * (x[:, i, None] - y[None, :, i]) ** 2)
        return K

    def diag(self, X):
        X = np.atleast_2d(np.asarray(X, float))
        return np.full(len(X), float(self._per_input(X.shape[1])[0].sum()))

    def __repr__(self):
        a, length = self._per_input(max(np.size(self.amplitude), np.size(self.length_scale)))
        return f"AdditiveRBF(amplitude={np.round(a, 3).tolist()}, length_scale={np.round(length, 3).tolist()})"
