"""A trained envelope — SVM, critic, error statistics, and what produced them — and its file.

The file's format (a safetensors file with mavguard's metadata and a checksum; version 2 with one
SVM, 3 with an SVM intersection) is in `mavguard.model_file`; loading executes nothing from the
file and needs neither torch nor scikit-learn. Inference is plain numpy, so the daemon's hot path
never enters torch.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .box import InputBox
from .envelope import Envelope, Limit
from .errors import ModelFileError
from .model_file import decode, encode
from .sign_gate import SignGate
from .svm_model import SVMIntersection, SVMParams  # noqa: F401  (SVMParams: imported from here too)
from .svm_model import check_svm_shapes, format_version_of, svm_from_parts, svm_to_parts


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

    def reward_rows(self, x_unit) -> np.ndarray:
        """`reward` of each row of ``x_unit`` as if it came alone, bit for bit: every layer is a
        stack of one-row products, which numpy hands to BLAS one row at a time (a many-row product
        takes BLAS's matrix kernel, whose sums round differently in the last bit). The health
        checks' critic: one sample live, a few hundred in a replay batch (`mavguard.health_rows`)."""
        x = np.asarray(x_unit, float)
        x = x.reshape(-1, x.shape[-1])
        twins = len(self.critics) > 1
        h = x[:, None, None, :] if twins else x[:, None, :]  # (row, [twin,] 1, in)
        act = _ACTIVATIONS[self.activation]
        for w, b in self._layers[:-1]:
            h = h @ w
            h += b
            h = act(h)
        if self.output == "qoi":
            if self.envelope is None:
                raise ValueError("a QoI critic needs the envelope's limits (EnvelopeModel sets them)")
            _, w, b = self._margins_of(self.envelope)
            m = h @ w
            m += b
            return -np.abs((m[:, 0, 0] if twins else m[:, 0]).min(axis=-1))  # the first twin's, as `reward`
        w, b = self._layers[-1]
        out = h @ w
        out += b
        out = out[:, :, 0, 0].min(axis=1) if twins else out[:, 0, 0]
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
    svm: SVMParams | SVMIntersection
    """The classifier: one SVM, or the minimum of one per QoI (`mavguard.svm_model`)."""
    critic: CriticParams | None
    error_stats: dict = field(default_factory=dict)
    """Critic error statistics for eq. 16–17: ``mean_weighted_err``, ``sigma_err``, ``r_err_max``, ``n``."""
    meta: dict = field(default_factory=dict)
    """Problem, sampler, seed, runs, cost, training config; free-form JSON."""
    gate: SignGate | None = None
    """A Gaussian process per QoI that the certificate also asks (`mavguard.sign_gate`); ``None``
    in files written before it and in models trained with ``--no-sign-gate``."""

    def __post_init__(self):
        if self.critic is not None and self.critic.output == "qoi":
            n_out = self.critic.critics[0][-1][0].shape[0]
            if n_out != len(self.envelope.qois):
                raise ValueError(f"the QoI critic estimates {n_out} QoIs; the envelope has {len(self.envelope.qois)}")
            self.critic.envelope = self.envelope
        if self.gate is not None:
            if len(self.gate.processes) != len(self.envelope.qois):
                raise ValueError(f"the sign gate has {len(self.gate.processes)} QoI processes; the envelope has "
                                 f"{len(self.envelope.qois)} QoIs")
            self.gate.envelope = self.envelope

    def sure_valid(self, a, k: float | None = None) -> np.ndarray:
        """Per row of physical inputs ``a``: the sign gate is sure it is valid, by ``k`` posterior sd
        (default: the gate's own; True without a gate)."""
        if self.gate is None:
            return np.ones(len(np.atleast_2d(a)), bool)
        return self.gate.sure_valid(self.box.to_unit(a), k)

    def decision_function(self, a) -> np.ndarray:
        """SVM decision value of physical inputs ``a`` ``(n, dim)`` (an intersection's: the least part's):
        ``>= 0`` is valid."""
        return self.svm.decision(self.box.to_unit(a))

    def predict_valid(self, a) -> np.ndarray:
        return self.decision_function(a) >= 0.0

    def critic_reward(self, a) -> np.ndarray:
        """The critic's estimate ``rbar(a)`` of the reward ``-|f_hat(a)|``."""
        if self.critic is None:
            raise ModelFileError(self.meta.get("path", "model"), "this model has no critic (sampler without one)")
        return self.critic.reward(self.box.to_unit(a))

    def critic_reward_rows(self, a) -> np.ndarray:
        """`critic_reward` of each row as if it came alone (`CriticParams.reward_rows`)."""
        if self.critic is None:
            raise ModelFileError(self.meta.get("path", "model"), "this model has no critic (sampler without one)")
        return self.critic.reward_rows(self.box.to_unit(a))

    # ------------------------------------------------------------------ the file's contents
    @property
    def format_version(self) -> int:
        """The model file version that holds this model: 2 with one SVM, 3 with an SVM intersection, 4 where its SVM warps its inputs."""
        return format_version_of(self.svm)

    def to_parts(self) -> tuple[dict, dict]:
        """``(header, arrays)``: the JSON-able description and the float64 arrays of the model
        (the SVM's as `mavguard.svm_model.svm_to_parts` lays them out, version `format_version`).
        ``meta["path"]`` (where a loaded model came from) is not part of it."""
        svm_header, arrays = svm_to_parts(self.svm)
        if self.critic is not None:
            for k, layers in enumerate(self.critic.critics):
                for i, (w, b) in enumerate(layers):
                    arrays[f"critic.{k}.{i}.weight"] = w
                    arrays[f"critic.{k}.{i}.bias"] = b
        header = {
            "box": self.box.as_dict(),
            "envelope": self.envelope.as_dict(),
            "svm": svm_header,
            "critic": None if self.critic is None else {
                "twins": len(self.critic.critics),
                "layers": len(self.critic.critics[0]),
                "activation": self.critic.activation,
                "output": self.critic.output,
                "out_mean": _plain(self.critic.out_mean),
                "out_scale": _plain(self.critic.out_scale),
            },
            "error_stats": self.error_stats,
            "meta": {k: v for k, v in self.meta.items() if k != "path"},
        }
        if self.gate is not None:
            header["gate"], gate_arrays = self.gate.to_parts()
            arrays.update(gate_arrays)
        return header, arrays

    @classmethod
    def from_parts(cls, header: dict, arrays: dict, path="model") -> "EnvelopeModel":
        """The model that `to_parts` described; ``ModelFileError`` naming ``path`` if they do not fit."""
        try:
            svm = svm_from_parts(header["svm"], arrays)
            critic = None
            if header["critic"] is not None:
                c = header["critic"]
                twins = [[(arrays[f"critic.{k}.{i}.weight"], arrays[f"critic.{k}.{i}.bias"]) for i in range(c["layers"])]
                         for k in range(c["twins"])]
                # version-1 files from before QoI critics hold reward critics
                critic = CriticParams(twins, c["activation"], c["out_mean"], c["out_scale"], c.get("output", "reward"))
            gate = None if header.get("gate") is None else SignGate.from_parts(header["gate"], arrays)
            model = cls(InputBox.from_dict(header["box"]), Envelope.from_dict(header["envelope"]), svm, critic,
                        dict(header.get("error_stats", {})), dict(header.get("meta", {})), gate)
            _check_shapes(model)
        except (KeyError, ValueError, TypeError, AttributeError, IndexError) as exc:
            raise ModelFileError(path, f"inconsistent contents: {type(exc).__name__}: {exc}") from None
        model.meta["path"] = str(path)
        return model

    def require(self, inputs, qois, limits=None) -> None:
        """Refuse (``ModelFileError``) a model for other inputs, QoIs or limits than the caller's.

        ``inputs`` and ``qois`` are names in order; ``limits`` (``Limit`` objects or their
        ``as_dict()`` form, in any order; ``None`` checks names only) are compared by QoI, kind,
        value and scale, so a model trained for another constraint set is not used by mistake.
        """
        path = self.meta.get("path", "model")
        if tuple(self.box.names) != tuple(inputs) or tuple(self.envelope.qois) != tuple(qois):
            raise ModelFileError(path, f"inputs {list(self.box.names)} / QoIs {list(self.envelope.qois)} do not match the "
                                       f"daemon's {list(inputs)} / {list(qois)}")
        if limits is None:
            return
        want = sorted(_limit_key(lim) for lim in limits)
        have = sorted(_limit_key(lim) for lim in self.envelope.limits)
        if want != have:
            raise ModelFileError(path, f"the model was trained for the limits {_limits_text(have)}, the daemon is set "
                                       f"for {_limits_text(want)}: use a model trained for these limits, or set them")


def _check_shapes(model: EnvelopeModel) -> None:
    """``ValueError`` unless the arrays chain: support vectors ``(n, dim)`` with ``n`` dual
    coefficients (of every part of an intersection), and each critic layer's ``W (out, in)``, ``b
    (out,)`` feeding the next from ``dim``."""
    dim = model.box.dim
    check_svm_shapes(model.svm, dim)
    for twin in [] if model.critic is None else model.critic.critics:
        width = dim
        for i, (w, b) in enumerate(twin):
            if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
                raise ValueError(f"critic layer {i}: weight {w.shape} and bias {b.shape} do not take {width} inputs")
            width = w.shape[0]
        n_out = len(model.envelope.qois) if model.critic.output == "qoi" else 1
        if width != n_out:
            raise ValueError(f"the critic gives {width} outputs where {n_out} are needed")
    if model.gate is not None and model.gate.inputs.shape[1] != dim:
        raise ValueError(f"the sign gate's runs have {model.gate.inputs.shape[1]} inputs where the box has {dim}")


def _plain(value):
    """A float or a list of floats, for the JSON header."""
    arr = np.asarray(value, float)
    return float(arr) if arr.ndim == 0 else [float(v) for v in arr]


def _limit_key(lim) -> tuple:
    d = (lim if isinstance(lim, Limit) else Limit.from_dict(lim)).as_dict()
    return d["qoi"], d["kind"], d["value"], d["scale"]


def _limits_text(keys) -> str:
    return ", ".join(f"{q} {'<=' if k == 'max' else '>='} {v:g} (scale {s:g})" for q, k, v, s in keys)


def save_model(model: EnvelopeModel, path) -> Path:
    """Write ``model`` to ``path`` (atomically: a partial file never replaces a good one)."""
    path = Path(path)
    data = encode(*model.to_parts(), version=model.format_version)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    tmp.write_bytes(data)
    tmp.replace(path)
    return path


def load_model(path) -> EnvelopeModel:
    """Read a model file; refuse anything that is not exactly what ``save_model`` wrote."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ModelFileError(path, f"cannot read: {exc.strerror}") from None
    return model_from_bytes(data, path)


def model_from_bytes(data: bytes, path="model") -> EnvelopeModel:
    """The model in a model file's bytes (``path`` names it in errors); checks as `load_model`."""
    return EnvelopeModel.from_parts(*decode(data, path), path)
