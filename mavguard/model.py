"""The model file: one trained envelope — SVM, critic, error statistics, and what produced them.

Layout (all integers little-endian)::

    b"MVGMODEL"  | u16 format version | u32 header length | header (UTF-8 JSON)
                 | u64 payload length | payload (torch.save of a flat dict of tensors)
                 | 32-byte SHA-256 of everything before it

Loading executes nothing from the file: the header is JSON and the payload is read with
``torch.load(..., weights_only=True)``; a wrong version, a truncated file or a checksum mismatch is
refused with ``ModelFileError``. Inference is plain numpy, so the daemon's hot path never enters
torch.
"""

from __future__ import annotations

import hashlib
import io
import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .box import InputBox
from .envelope import Envelope
from .errors import ModelFileError

MAGIC = b"MVGMODEL"
FORMAT_VERSION = 1


@dataclass
class SVMParams:
    """An RBF SVM in the normalized input space:
    ``s(x) = sum_i c_i exp(-gamma |scale * (x - sv_i)|^2) + b`` (``scale`` per input dimension,
    ones unless the classifier learned which inputs matter; an ARD kernel, still a product over
    dimensions).

    ``s >= 0`` means valid (label +1).
    """

    support_vectors: np.ndarray
    dual_coef: np.ndarray
    intercept: float
    gamma: float
    scale: np.ndarray | None = None
    """Per-dimension factor applied to the inputs and the support vectors (``None``: ones)."""

    def __post_init__(self):
        dim = np.asarray(self.support_vectors).shape[1]
        self.scale = np.ones(dim) if self.scale is None else np.asarray(self.scale, float).reshape(-1)
        if self.scale.shape != (dim,) or not np.all(np.isfinite(self.scale) & (self.scale > 0)):
            raise ValueError(f"SVM scale must be {dim} positive numbers, got {self.scale.tolist()}")

    @property
    def isotropic(self) -> bool:
        return bool(np.all(self.scale == 1.0))

    def decision(self, x_unit) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x_unit, float))
        sv = self.support_vectors
        if not self.isotropic:
            x, sv = x * self.scale, sv * self.scale
        # |x - sv|^2 = |x|^2 + |sv|^2 - 2 x.sv, clipped at 0 against round-off
        d2 = (x * x).sum(1)[:, None] + (sv * sv).sum(1)[None, :] - 2.0 * x @ sv.T
        np.maximum(d2, 0.0, out=d2)
        return np.exp(-self.gamma * d2) @ self.dual_coef + self.intercept

    @classmethod
    def from_sklearn(cls, svc, scale=None) -> "SVMParams":
        """From a fitted binary ``sklearn.svm.SVC`` with an RBF kernel and classes ``[-1, +1]``;
        ``scale``: the per-dimension factor the SVC's inputs were multiplied by (its support
        vectors are stored unscaled)."""
        classes = list(svc.classes_)
        if classes != [-1, 1]:
            raise ValueError(f"expected classes [-1, 1] (invalid, valid), got {classes}")
        gamma = float(svc._gamma)
        sv = np.array(svc.support_vectors_, float)
        if scale is not None:
            sv = sv / np.asarray(scale, float)
        return cls(sv, np.array(svc.dual_coef_[0], float), float(svc.intercept_[0]), gamma, scale)


@dataclass
class CriticParams:
    """The critic: MLPs on the normalized input.

    ``output = "reward"`` is the paper's ``Q_theta``: twin MLPs, prediction = min over twins of
    ``mlp(x) * out_scale + out_mean``, the estimated reward ``rbar``.

    ``output = "qoi"`` (ours): one MLP estimates the QoIs, ``q = mlp(x) * out_scale + out_mean``
    (per QoI), and ``rbar = -|f_hat(q)|`` by the envelope's known limits (eq. 3, 11). The QoIs are
    smooth where ``-|f_hat|`` has its kink, on the boundary, which is where certification needs the
    critic most; a few hundred runs learn them (see training.trainer.qoi_critic).
    """

    critics: list  # list of twins, each a list of (W (out, in), b (out,))
    activation: str = "relu"
    out_mean: float | np.ndarray = 0.0
    out_scale: float | np.ndarray = 1.0
    output: str = "reward"
    envelope: Envelope | None = None
    """The limits that turn estimated QoIs into ``rbar`` (``output = "qoi"``; set by EnvelopeModel)."""

    def __post_init__(self):
        if self.output not in ("reward", "qoi"):
            raise ValueError(f"critic output {self.output!r} is not 'reward' or 'qoi'")
        if self.output == "qoi":  # one per QoI
            self.out_mean = np.asarray(self.out_mean, float).reshape(-1)
            self.out_scale = np.asarray(self.out_scale, float).reshape(-1)
        else:
            self.out_mean, self.out_scale = float(self.out_mean), float(self.out_scale)
        if len({tuple(w.shape for w, _ in layers) for layers in self.critics}) != 1:
            raise ValueError("the critic's twins differ in shape")
        # points as rows, weights as (in, out): one twin as plain matrices, several as one batch
        # of them ((twin, in, out) weights, (twin, 1, out) biases)
        def stack(i):
            w = np.stack([np.asarray(layers[i][0], float).T for layers in self.critics])
            b = np.stack([np.asarray(layers[i][1], float) for layers in self.critics])[:, None, :]
            return (np.ascontiguousarray(w[0]), b[0, 0].copy()) if len(self.critics) == 1 else (w, b)
        self._layers = [stack(i) for i in range(len(self.critics[0]))]
        self._margin_layer = None  # (envelope, weights, biases): the last layer with the limits folded in

    def qois(self, x_unit) -> np.ndarray:
        """The estimated QoIs ``(n, n_qoi)`` (``output = "qoi"``; the first twin's)."""
        w, b = self._layers[-1]
        out = self._hidden(x_unit) @ w
        out += b
        return (out if out.ndim == 2 else out[0]) * self.out_scale + self.out_mean

    def reward(self, x_unit) -> np.ndarray:
        """``rbar`` at each row of ``x_unit``."""
        if self.output == "qoi":
            if self.envelope is None:
                raise ValueError("a QoI critic needs the envelope's limits (EnvelopeModel sets them)")
            _, w, b = self._margins_of(self.envelope)
            m = self._hidden(x_unit) @ w
            m += b
            return -np.abs(m.min(axis=-1) if m.ndim == 2 else m[0].min(axis=-1))
        w, b = self._layers[-1]
        out = self._hidden(x_unit) @ w
        out += b
        out = out[:, 0] if out.ndim == 2 else out[:, :, 0].min(axis=0)
        if self.out_scale != 1.0 or self.out_mean != 0.0:
            out = out * self.out_scale + self.out_mean
        return out

    def _margins_of(self, envelope):
        """The last layer giving the per-limit margins (envelope.margins of the estimated QoIs)
        directly: ``m_j = sign_j (q_i - value_j) / s_j`` with ``q = out * out_scale + out_mean`` is
        affine in the layer's output, so it folds into the layer's weights (equal to computing the
        QoIs first up to float64 rounding; one matmul instead of six passes)."""
        if self._margin_layer is None or self._margin_layer[0] is not envelope:
            w, b = self._layers[-1]
            idx = envelope._idx
            gain = envelope._sign * self.out_scale[idx] / envelope._scale
            shift = envelope._sign * (self.out_mean[idx] - envelope._value) / envelope._scale
            self._margin_layer = (envelope, np.ascontiguousarray(w[..., idx] * gain), b[..., idx] * gain + shift)
        return self._margin_layer

    def _hidden(self, x_unit) -> np.ndarray:
        """The last hidden layer's activations: ``(n, width)``, or ``(twin, n, width)`` for twins.
        A few large numpy calls (the daemon evaluates tens of points per setpoint)."""
        h = np.asarray(x_unit, float)
        if h.ndim == 1:
            h = h[None, :]
        act = _ACTIVATIONS[self.activation]
        for w, b in self._layers[:-1]:
            h = h @ w
            h += b
            h = act(h)
        return h

    @classmethod
    def from_export(cls, export: dict) -> "CriticParams":
        critics = export.get("critics") or [export["layers"]]
        twins = [[(np.asarray(w, float), np.asarray(b, float)) for w, b in layers] for layers in critics]
        return cls(twins, export.get("activation", "relu"), export.get("out_mean", 0.0), export.get("out_scale", 1.0),
                   export.get("output", "reward"))


# each may overwrite its argument (a layer's fresh output): one pass, no new array for the common two
_ACTIVATIONS = {
    "relu": lambda h: np.maximum(h, 0.0, out=h),
    "tanh": lambda h: np.tanh(h, out=h),
    "silu": lambda h: h / (1.0 + np.exp(-h)),
    "elu": lambda h: np.where(h > 0, h, np.expm1(np.minimum(h, 0.0))),
}


@dataclass
class EnvelopeModel:
    """A trained envelope as the daemon and the evaluator use it. Inputs are physical units."""

    box: InputBox
    envelope: Envelope
    svm: SVMParams
    critic: CriticParams | None
    error_stats: dict = field(default_factory=dict)
    """Critic error statistics for eq. 16–17: ``mean_weighted_err``, ``sigma_err``, ``r_err_max``, ``n``."""
    meta: dict = field(default_factory=dict)
    """Problem, sampler, seed, runs, cost, training config; free-form JSON."""

    def __post_init__(self):
        if self.critic is not None and self.critic.output == "qoi":
            n_out = self.critic.critics[0][-1][0].shape[0]
            if n_out != len(self.envelope.qois):
                raise ValueError(f"the QoI critic estimates {n_out} QoIs; the envelope has {len(self.envelope.qois)}")
            self.critic.envelope = self.envelope

    def decision_function(self, a) -> np.ndarray:
        """SVM decision value of physical inputs ``a`` ``(n, dim)``: ``>= 0`` is valid."""
        return self.svm.decision(self.box.to_unit(a))

    def predict_valid(self, a) -> np.ndarray:
        return self.decision_function(a) >= 0.0

    def critic_reward(self, a) -> np.ndarray:
        """The critic's estimate ``rbar(a)`` of the reward ``-|f_hat(a)|``."""
        if self.critic is None:
            raise ModelFileError(self.meta.get("path", "model"), "this model has no critic (sampler without one)")
        return self.critic.reward(self.box.to_unit(a))

    # ------------------------------------------------------------------ serialization
    def _tensors(self) -> dict:
        t = {
            "svm.support_vectors": self.svm.support_vectors,
            "svm.dual_coef": self.svm.dual_coef,
        }
        if self.critic is not None:
            for k, layers in enumerate(self.critic.critics):
                for i, (w, b) in enumerate(layers):
                    t[f"critic.{k}.{i}.weight"] = w
                    t[f"critic.{k}.{i}.bias"] = b
        return t

    def _header(self) -> dict:
        return {
            "box": self.box.as_dict(),
            "envelope": self.envelope.as_dict(),
            "svm": {"intercept": self.svm.intercept, "gamma": self.svm.gamma,
                    **({} if self.svm.isotropic else {"scale": _plain(self.svm.scale)})},
            "critic": None if self.critic is None else {
                "twins": len(self.critic.critics),
                "layers": len(self.critic.critics[0]),
                "activation": self.critic.activation,
                "output": self.critic.output,
                "out_mean": _plain(self.critic.out_mean),
                "out_scale": _plain(self.critic.out_scale),
            },
            "error_stats": self.error_stats,
            "meta": self.meta,
        }


def _plain(value):
    """A float or a list of floats, for the JSON header."""
    arr = np.asarray(value, float)
    return float(arr) if arr.ndim == 0 else [float(v) for v in arr]


def save_model(model: EnvelopeModel, path) -> Path:
    """Write ``model`` to ``path`` (atomically: a partial file never replaces a good one)."""
    import torch

    path = Path(path)
    header = json.dumps(model._header(), sort_keys=True, allow_nan=False).encode()
    buf = io.BytesIO()
    torch.save({k: torch.from_numpy(np.ascontiguousarray(v, dtype=np.float64)) for k, v in model._tensors().items()}, buf)
    payload = buf.getvalue()
    body = MAGIC + struct.pack("<HI", FORMAT_VERSION, len(header)) + header + struct.pack("<Q", len(payload)) + payload
    data = body + hashlib.sha256(body).digest()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    tmp.write_bytes(data)
    tmp.replace(path)
    return path


def load_model(path) -> EnvelopeModel:
    """Read a model file; refuse anything that is not exactly what ``save_model`` wrote."""
    import torch

    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ModelFileError(path, f"cannot read: {exc.strerror}") from None
    fixed = len(MAGIC) + 6
    if data[: len(MAGIC)] != MAGIC[: len(data)] or len(data) == 0:
        raise ModelFileError(path, "not a mavguard model file (train one with `mavguard-train fit ... --out MODEL`)")
    if len(data) < fixed:
        raise ModelFileError(path, f"truncated ({len(data)} bytes)")
    version, hlen = struct.unpack_from("<HI", data, len(MAGIC))
    if version != FORMAT_VERSION:
        raise ModelFileError(path, f"model format version {version}; this mavguard reads version {FORMAT_VERSION}: retrain or use a matching mavguard")
    if len(data) < fixed + hlen + 8 + 32:
        raise ModelFileError(path, f"truncated ({len(data)} bytes)")
    (plen,) = struct.unpack_from("<Q", data, fixed + hlen)
    end = fixed + hlen + 8 + plen
    if len(data) != end + 32:
        raise ModelFileError(path, f"truncated or padded: {len(data)} bytes where {end + 32} were written")
    if hashlib.sha256(data[:end]).digest() != data[end:]:
        raise ModelFileError(path, "checksum mismatch: the file was altered or damaged")
    try:
        header = json.loads(data[fixed: fixed + hlen])
    except ValueError as exc:
        raise ModelFileError(path, f"inconsistent contents: the header is not JSON ({exc})") from None
    try:
        tensors = torch.load(io.BytesIO(data[fixed + hlen + 8: end]), weights_only=True)
    except Exception as exc:  # weights_only refuses anything but tensors; say so, never run it
        raise ModelFileError(path, f"payload is not a plain tensor dict ({type(exc).__name__})") from None
    if not isinstance(tensors, dict) or not all(isinstance(v, torch.Tensor) for v in tensors.values()):
        raise ModelFileError(path, "payload is not a plain tensor dict")
    try:
        arrays = {str(k): v.numpy() for k, v in tensors.items()}
        svm = SVMParams(arrays["svm.support_vectors"], arrays["svm.dual_coef"], float(header["svm"]["intercept"]),
                        float(header["svm"]["gamma"]), header["svm"].get("scale"))
        critic = None
        if header["critic"] is not None:
            c = header["critic"]
            twins = [[(arrays[f"critic.{k}.{i}.weight"], arrays[f"critic.{k}.{i}.bias"]) for i in range(c["layers"])] for k in range(c["twins"])]
            # files from before QoI critics hold reward critics
            critic = CriticParams(twins, c["activation"], c["out_mean"], c["out_scale"], c.get("output", "reward"))
        model = EnvelopeModel(InputBox.from_dict(header["box"]), Envelope.from_dict(header["envelope"]), svm, critic,
                              header.get("error_stats", {}), header.get("meta", {}))
    except (KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise ModelFileError(path, f"inconsistent contents: {exc}") from None
    model.meta["path"] = str(path)
    return model
