"""The classifier a model file ships: an RBF SVM, or the intersection of one SVM per QoI.

The paper's classifier is one SVM over the inputs (Algorithm 1, line 19). The envelope is an
intersection (eq. 3: ``f_hat = min_i m_i``, valid where every limit holds), and one SVM must draw
its corners and edges with its kernel: on the quadrotor, whose six limits are a slab in each of
``p``, ``phi_dot`` and ``theta_dot``, an SVM fitted to a QoI regression's labels disagrees with the
regression's own sign on about 1 % of the box, half of the model's error. An SVM per QoI fits one
smooth boundary each and the minimum draws the corners exactly (`SVMIntersection`, ours; the
trainer chooses it, `training.classifier`). Both are plain numpy, as the daemon needs.

Either may see its inputs warped (ours, format version 4): each unit coordinate through its own
Kumaraswamy CDF (`kumaraswamy_warp`), the warp the QoI regression it was fitted to learned
(`training.gp_kernels.additive_kernel`). Where the boundary is steep at one end of an input and flat
at the other (bar10's ``sum(l_i / E_i) = u0`` bends hard at small ``E_i``), an RBF SVM in the unit
box spends thousands of support vectors on the bend and still rounds it off; in the warped inputs
it is nearly flat (bar10 akmcs_cover@300 seed 5, fitted to the same warped regression, its own sign
3.46 % misclassified: in the unit box 5.76 % with 4,050 support vectors, warped 3.71 % with 590).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def kumaraswamy_warp(x, p, q) -> np.ndarray:
    """Each unit coordinate (``[-1, 1]``) through ``2 (1 - (1 - s^p)^q) - 1`` with ``s = (x + 1) / 2``,
    ``p`` and ``q`` per dimension: a monotone map of the box onto itself, the identity at ``p = q = 1``.
    A coordinate outside the box is taken at the box's nearest face (the warp is defined on it)."""
    s = np.clip((np.asarray(x, float) + 1.0) / 2.0, 0.0, 1.0)
    return 1.0 - 2.0 * (1.0 - s ** np.asarray(p, float)) ** np.asarray(q, float)


@dataclass
class SVMParams:
    """An RBF SVM in the normalized input space:
    ``s(x) = sum_i c_i exp(-gamma |scale * (w(x) - sv_i)|^2) + b`` (``scale`` per input dimension,
    ones unless the classifier learned which inputs matter; an ARD kernel, still a product over
    dimensions). ``w`` is `kumaraswamy_warp` with ``warp = [p, q]`` (each of ``dim`` exponents), or
    the identity without one; the support vectors are points of the warped box.

    ``s >= 0`` means valid (label +1).
    """

    support_vectors: np.ndarray
    dual_coef: np.ndarray
    intercept: float
    gamma: float
    scale: np.ndarray | None = None
    """Per-dimension factor applied to the inputs and the support vectors (``None``: ones)."""
    warp: np.ndarray | None = None
    """``(2, dim)``: the Kumaraswamy exponents ``p`` and ``q`` of each input (``None``: no warp)."""

    def __post_init__(self):
        dim = np.asarray(self.support_vectors).shape[1]
        self.scale = np.ones(dim) if self.scale is None else np.asarray(self.scale, float).reshape(-1)
        if self.scale.shape != (dim,) or not np.all(np.isfinite(self.scale) & (self.scale > 0)):
            raise ValueError(f"SVM scale must be {dim} positive numbers, got {self.scale.tolist()}")
        if self.warp is not None:
            self.warp = np.asarray(self.warp, float)
            if self.warp.shape != (2, dim) or not np.all(np.isfinite(self.warp) & (self.warp > 0)):
                raise ValueError(f"SVM warp must be 2 rows of {dim} positive exponents, got {self.warp.tolist()}")

    def warped(self, x_unit) -> np.ndarray:
        """The inputs as the kernel sees them (unit box, warped where the SVM has a warp)."""
        x = np.atleast_2d(np.asarray(x_unit, float))
        return x if self.warp is None else kumaraswamy_warp(x, self.warp[0], self.warp[1])

    @property
    def isotropic(self) -> bool:
        return bool(np.all(self.scale == 1.0))

    def decision(self, x_unit) -> np.ndarray:
        x = self.warped(x_unit)
        sv = self.support_vectors
        if not self.isotropic:
            x, sv = x * self.scale, sv * self.scale
        # |x - sv|^2 = |x|^2 + |sv|^2 - 2 x.sv, clipped at 0 against round-off; in place, the same
        # operations in the same order (replay evaluates thousands of rows against every support vector)
        d2 = (x * x).sum(1)[:, None] + (sv * sv).sum(1)[None, :]
        d2 -= 2.0 * x @ sv.T
        np.maximum(d2, 0.0, out=d2)
        d2 *= -self.gamma
        return np.exp(d2, out=d2) @ self.dual_coef + self.intercept

    @classmethod
    def from_sklearn(cls, svc, scale=None, warp=None) -> "SVMParams":
        """From a fitted binary ``sklearn.svm.SVC`` with an RBF kernel and classes ``[-1, +1]``;
        ``scale``: the per-dimension factor the SVC's inputs were multiplied by (its support
        vectors are stored unscaled); ``warp``: the exponents the inputs were warped by before."""
        classes = list(svc.classes_)
        if classes != [-1, 1]:
            raise ValueError(f"expected classes [-1, 1] (invalid, valid), got {classes}")
        gamma = float(svc._gamma)
        sv = np.array(svc.support_vectors_, float)
        if scale is not None:
            sv = sv / np.asarray(scale, float)
        return cls(sv, np.array(svc.dual_coef_[0], float), float(svc.intercept_[0]), gamma, scale, warp)


@dataclass
class SVMIntersection:
    """Ours: valid where every part is, ``s(x) = min_k s_k(x)`` over SVMs ``s_k`` (`SVMParams`),
    each fitted to the limits of one QoI (``qois[k]``; the trainer's choice, `training.classifier`).

    ``s >= 0`` exactly where every ``s_k >= 0``; the size of ``s`` is the least part's, each in its
    own SVM's units (the selector ranks by it, it certifies by the sign and the critic)."""

    parts: tuple
    qois: tuple
    """The QoI whose limits each part learned (for a reader of the model file)."""

    def __post_init__(self):
        self.parts, self.qois = tuple(self.parts), tuple(str(q) for q in self.qois)
        if len(self.parts) < 2 or len(self.qois) != len(self.parts):
            raise ValueError(f"an SVM intersection needs two or more parts, each with its QoI; got {len(self.parts)} "
                             f"parts and {len(self.qois)} QoIs")
        dims = {np.asarray(p.support_vectors).shape[1] for p in self.parts}
        if len(dims) != 1:
            raise ValueError(f"the parts' support vectors have {sorted(dims)} dimensions: they must share one input box")

    @property
    def support_vectors(self) -> np.ndarray:
        """Every part's support vectors, part after part (their count is the daemon's cost)."""
        return np.vstack([p.support_vectors for p in self.parts])

    def decision(self, x_unit) -> np.ndarray:
        return np.min([p.decision(x_unit) for p in self.parts], axis=0)


# ---------------------------------------------------------------------- in the model file
# (`mavguard.model.EnvelopeModel.to_parts` / `from_parts`; the format is `mavguard.model_file`'s)

def format_version_of(svm) -> int:
    """The model file version that carries ``svm``: 4 for warped inputs (a reader from before would
    take the warped box for the unit one), else 2 for one SVM and 3 for an intersection."""
    if any(p.warp is not None for p in (svm.parts if isinstance(svm, SVMIntersection) else (svm,))):
        return 4
    return 3 if isinstance(svm, SVMIntersection) else 2


def svm_to_parts(svm) -> tuple[dict, dict]:
    """``(header, arrays)`` of the classifier: one SVM as version 2 wrote it (``svm.support_vectors``,
    ``svm.dual_coef``; intercept, gamma and a non-isotropic scale in the header), an intersection as
    ``{"parts": [{"qoi", "intercept", "gamma", "scale"?}, ...]}`` with ``svm.K.*`` per part ``K``."""
    if not isinstance(svm, SVMIntersection):
        return _header(svm), {"svm.support_vectors": svm.support_vectors, "svm.dual_coef": svm.dual_coef}
    arrays = {}
    for k, part in enumerate(svm.parts):
        arrays[f"svm.{k}.support_vectors"], arrays[f"svm.{k}.dual_coef"] = part.support_vectors, part.dual_coef
    return {"parts": [{"qoi": q, **_header(p)} for p, q in zip(svm.parts, svm.qois)]}, arrays


def svm_from_parts(header: dict, arrays: dict):
    """The classifier `svm_to_parts` described (``KeyError``, ``ValueError``, ``TypeError`` if not)."""
    if "parts" not in header:
        return _params(header, arrays, "svm")
    parts = header["parts"]
    if not isinstance(parts, list):
        raise TypeError(f"the SVM's parts are a {type(parts).__name__}, not a list")
    return SVMIntersection([_params(p, arrays, f"svm.{k}") for k, p in enumerate(parts)], [p["qoi"] for p in parts])


def check_svm_shapes(svm, dim: int) -> None:
    """``ValueError`` unless every SVM (the one, or each part) has support vectors ``(n, dim)``
    and ``n`` dual coefficients."""
    for k, part in enumerate(svm.parts if isinstance(svm, SVMIntersection) else (svm,)):
        sv, coef = part.support_vectors, part.dual_coef
        if sv.ndim != 2 or sv.shape[1] != dim or coef.shape != (sv.shape[0],):
            which = f"part {k}: " if isinstance(svm, SVMIntersection) else ""
            raise ValueError(f"{which}support vectors {sv.shape} and dual coefficients {coef.shape} do not fit "
                             f"{dim} inputs")


def _header(svm: SVMParams) -> dict:
    return {"intercept": svm.intercept, "gamma": svm.gamma,
            **({} if svm.isotropic else {"scale": [float(v) for v in svm.scale]}),
            **({} if svm.warp is None else {"warp": [[float(v) for v in row] for row in svm.warp]})}


def _params(header: dict, arrays: dict, prefix: str) -> SVMParams:
    return SVMParams(arrays[f"{prefix}.support_vectors"], arrays[f"{prefix}.dual_coef"], float(header["intercept"]),
                     float(header["gamma"]), header.get("scale"), header.get("warp"))
