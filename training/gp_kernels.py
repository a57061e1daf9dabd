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

Each one-input curve is also warped (ours, after Snoek et al. 2014, "Input warping for Bayesian
optimization of non-stationary functions"): the RBF sees ``w_i(x_i)``, the Kumaraswamy CDF
``1 - (1 - s^p_i)^q_i`` of ``s = (x_i + 1) / 2`` mapped back to ``[-1, 1]``, its ``p_i`` and
``q_i`` fitted with the rest. One length scale cannot follow a curve that is steep at one end of
the box and flat at the other (``1 / E`` on ``E`` in 1-10); the warp stretches the steep end.
``p = q = 1`` is no warp. bar10, the runs of the 15 akmcs_cover@300 fits of seeds 5-19, the sign of
the additive GP: unwarped 5.12 % (4.04-6.01) of the test set misclassified, warped 3.23 % (2.38-3.81)
with exponents in (0.2, 5) (`WARP_BOUNDS` is narrower now);
a fixed ``sqrt`` or ``log E`` warp of every input, chosen knowing the form, 3.12 / 3.17 %. 150 random
runs (seeds 3-5): unwarped 6.6-8.6 %, warped 3.0-3.6 %. The daemon's SVM is fitted in the same
warped inputs (`mavguard.svm_model`), or it loses what the warp gained.
"""

from __future__ import annotations

import numpy as np
from mavguard.svm_model import kumaraswamy_warp
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Hyperparameter, Kernel, WhiteKernel


def qoi_kernel(dim: int, min_length: float = 1e-2):
    """constant * ARD RBF on the unit box (length scales from ``min_length`` to 100) plus a small
    white term (at most 0.1 of the standardized variance)."""
    return ConstantKernel(1.0, (1e-3, 1e3)) * RBF(np.ones(dim), (min_length, 1e2)) + WhiteKernel(1e-4, (1e-8, 1e-1))


WARP_BOUNDS = (0.5, 2.0)
"""The Kumaraswamy exponents' range, a mild warp (``sqrt`` at most: the slope at most doubled or
halved over most of the box). Maximum likelihood has no prior to hold the exponents back, and
where a QoI has a pole a strong warp fits the runs better held out and worse far from them:
nonconvex akmcs_cover@150 seed 2 (``tan`` in ``a2``), the additive GP's sign misclassified 2.62 %
with exponents in (0.2, 5) (``q`` at 5), 1.90 % in (1/3, 3), 0.96 % in (0.5, 2), unwarped 0.98 %;
bar10's runs (seeds 5 / 6 / 7) lose nothing: 3.46 / 2.69 / 2.81 %, 3.42 / 2.57 / 2.56 %, 3.42 /
2.56 / 2.90 %. Chosen after seeing nonconvex seed 2 in the bench."""


def additive_kernel(dim: int, min_length: float = 1e-2, warp: bool = True):
    """`AdditiveRBF` over the ``dim`` inputs (each amplitude from 1e-4 to 100 of the standardized
    variance, starting at ``1 / dim``; length scales as `qoi_kernel`'s), each input warped (``warp``;
    exponents in `WARP_BOUNDS`, starting at no warp), plus `qoi_kernel`'s white term."""
    warp_bounds = WARP_BOUNDS if warp else "fixed"
    return (AdditiveRBF(np.full(dim, 1.0 / dim), np.ones(dim), np.ones(dim), np.ones(dim), (1e-4, 1e2), (min_length, 1e2), warp_bounds)
            + WhiteKernel(1e-4, (1e-8, 1e-1)))


class AdditiveRBF(Kernel):
    """``k(x, x') = sum_i a_i exp(-(w_i(x_i) - w_i(x'_i))^2 / (2 l_i^2))``: one RBF per input, its
    amplitude ``a_i``, length scale ``l_i`` and warp exponents ``p_i``, ``q_i`` hyper-parameters
    (fitted on the log scale, as scikit-learn's). ``w_i(x) = 2 (1 - (1 - s^p_i)^q_i) - 1`` with
    ``s = (x + 1) / 2`` clipped to the box: the identity at ``p = q = 1``, and not applied when the
    warp is fixed there (``warp_bounds="fixed"``, the plain sum of RBFs)."""

    def __init__(self, amplitude=1.0, length_scale=1.0, warp_p=1.0, warp_q=1.0, amplitude_bounds=(1e-4, 1e2),
                 length_scale_bounds=(1e-2, 1e2), warp_bounds="fixed"):
        self.amplitude = amplitude
        self.length_scale = length_scale
        self.warp_p = warp_p
        self.warp_q = warp_q
        self.amplitude_bounds = amplitude_bounds
        self.length_scale_bounds = length_scale_bounds
        self.warp_bounds = warp_bounds

    @property
    def hyperparameter_amplitude(self):
        return Hyperparameter("amplitude", "numeric", self.amplitude_bounds, np.size(self.amplitude))

    @property
    def hyperparameter_length_scale(self):
        return Hyperparameter("length_scale", "numeric", self.length_scale_bounds, np.size(self.length_scale))

    # scikit-learn orders theta by these properties' names: amplitude, length_scale, warp_p, warp_q
    @property
    def hyperparameter_warp_p(self):
        return Hyperparameter("warp_p", "numeric", self.warp_bounds, np.size(self.warp_p))

    @property
    def hyperparameter_warp_q(self):
        return Hyperparameter("warp_q", "numeric", self.warp_bounds, np.size(self.warp_q))

    def is_stationary(self):
        return self._unwarped()

    def _per_input(self, dim: int | None = None) -> tuple[np.ndarray, ...]:
        """Amplitudes, length scales and the warp's ``p`` and ``q``, each broadcast to ``dim`` inputs
        (by default the most any of them holds)."""
        values = (self.amplitude, self.length_scale, self.warp_p, self.warp_q)
        dim = max(np.size(v) for v in values) if dim is None else dim
        return tuple(np.broadcast_to(np.atleast_1d(np.asarray(v, float)), (dim,))
                     for v in values)

    def _unwarped(self) -> bool:
        return (isinstance(self.warp_bounds, str) and self.warp_bounds == "fixed"
                and bool(np.all(np.asarray(self.warp_p) == 1) and np.all(np.asarray(self.warp_q) == 1)))

    def _warped(self, X: np.ndarray) -> np.ndarray:
        """``w(X)``: the inputs as the RBFs see them (``X`` itself where the warp is not applied)."""
        if self._unwarped():
            return X
        _, _, p, q = self._per_input(X.shape[1])
        return kumaraswamy_warp(X, p, q)

    def _warp_gradient(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The derivatives of ``w(X)`` in ``log p`` and ``log q``: asked only where the exponents are
        fitted (not on a prediction's inputs)."""
        _, _, p, q = self._per_input(X.shape[1])
        s = np.clip((X + 1.0) / 2.0, 0.0, 1.0)
        inside = (s > 1e-12) & (s < 1.0 - 1e-12)  # at the box's ends both derivatives are 0 (their limits)
        s = np.where(inside, s, 0.5)
        sp = s**p
        r = 1.0 - sp
        dp = np.where(inside, 2.0 * q * r ** (q - 1.0) * sp * np.log(s) * p, 0.0)
        dq = np.where(inside, -2.0 * r**q * np.log(r) * q, 0.0)
        return dp, dq

    def __call__(self, X, Y=None, eval_gradient=False):
        X = np.atleast_2d(np.asarray(X, float))
        a, length, _, _ = self._per_input(X.shape[1])
        w = self._warped(X)
        if Y is None:
            diff = (w[:, None, :] - w[None, :, :]) / length  # (n, n, dim)
            d2 = diff**2
            E = np.exp(-0.5 * d2)
            K = E @ a
            if not eval_gradient:
                return K
            Ea = E * a
            grads = []  # d K / d log(theta), scikit-learn's convention, in theta's order
            if not self.hyperparameter_amplitude.fixed:
                grads.append(Ea)
            if not self.hyperparameter_length_scale.fixed:
                grads.append(Ea * d2)
            fixed = (self.hyperparameter_warp_p.fixed, self.hyperparameter_warp_q.fixed)
            if not all(fixed):
                for fix, dw in zip(fixed, self._warp_gradient(X)):
                    if not fix:
                        grads.append(-Ea * diff / length * (dw[:, None, :] - dw[None, :, :]))
            return K, (np.concatenate(grads, axis=2) if grads else np.empty((len(X), len(X), 0)))
        if eval_gradient:
            raise ValueError("Gradient can only be evaluated when Y is None.")
        v = self._warped(np.atleast_2d(np.asarray(Y, float)))
        K = np.zeros((len(w), len(v)))
        for i in range(w.shape[1]):  # one input at a time: no (n, m, dim) array for a long Y
            K += a[i] * np.exp(-0.5 * ((w[:, i, None] - v[None, :, i]) / length[i]) ** 2)
        return K

    def diag(self, X):
        X = np.atleast_2d(np.asarray(X, float))
        return np.full(len(X), float(self._per_input(X.shape[1])[0].sum()))

    def __repr__(self):
        a, length, p, q = self._per_input()
        warp = "" if self._unwarped() else f", warp_p={np.round(p, 2).tolist()}, warp_q={np.round(q, 2).tolist()}"
        return f"AdditiveRBF(amplitude={np.round(a, 3).tolist()}, length_scale={np.round(length, 3).tolist()}{warp})"


def kumaraswamy_unwarp(z, p, q) -> np.ndarray:
    """The inverse of `mavguard.svm_model.kumaraswamy_warp` on the box (``z`` outside it taken at its face)."""
    t = np.clip((np.asarray(z, float) + 1.0) / 2.0, 0.0, 1.0)
    return 2.0 * (1.0 - (1.0 - t) ** (1.0 / np.asarray(q, float))) ** (1.0 / np.asarray(p, float)) - 1.0


def fitted_warp(kernel) -> np.ndarray | None:
    """``[p, q]`` ``(2, dim)`` of a fitted `additive_kernel` (an `AdditiveRBF` plus the white term)
    whose inputs are warped; ``None`` for any other kernel, or one fitted without a warp."""
    k = getattr(kernel, "k1", None)
    if not isinstance(k, AdditiveRBF) or k._unwarped():
        return None
    _, _, p, q = k._per_input()
    return np.vstack([p, q])
