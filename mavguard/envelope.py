"""The go/no-go envelope: limits on quantities of interest, normalized margins, reward.

Paper Section II, eq. 1–3 and 11. A max limit ``y_i <= y_max`` gives the margin
``m_i = (y_max - y_i) / s_i`` and a min limit ``y_i >= y_min`` gives ``m_i = (y_i - y_min) / s_i``;
the scale ``s_i`` is ``|limit|`` unless one is given (a limit of 0 needs one). For ``y_max > 0``
this is exactly the paper's ``1 - y_i / y_max_i`` (eq. 2). ``f_hat = min_i m_i`` (eq. 3); valid
iff ``f_hat >= 0``; reward ``r = -|f_hat|`` (eq. 11). Everything is vectorized over a batch:
QoIs come in as ``(n, n_qoi)`` and margins go out as ``(n,)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ConfigError

KINDS = ("max", "min")


@dataclass(frozen=True)
class Limit:
    """One constraint on one quantity of interest."""

    qoi: str
    """Name of the quantity of interest it bounds."""
    kind: str
    """``max`` (``y <= value``) or ``min`` (``y >= value``)."""
    value: float
    """The limit, in the QoI's own unit."""
    scale: float | None = None
    """Normalization of the margin; ``|value|`` when not given (required when ``value == 0``)."""

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ConfigError(f"limits[{self.qoi}].kind", f"{self.kind!r} is not a limit kind", "max, min")
        if not np.isfinite(self.value):
            raise ConfigError(f"limits[{self.qoi}].value", f"{self.value!r} is not finite", "a finite number")
        if self.scale is None and self.value == 0:
            raise ConfigError(f"limits[{self.qoi}].scale", "a limit of 0 needs an explicit scale", "a number > 0")
        if self.scale is not None and not (np.isfinite(self.scale) and self.scale > 0):
            raise ConfigError(f"limits[{self.qoi}].scale", f"{self.scale!r} is not a positive number", "a number > 0")

    @property
    def s(self) -> float:
        return float(self.scale) if self.scale is not None else abs(float(self.value))

    @property
    def sign(self) -> float:
        """``+1`` for a min limit, ``-1`` for a max one: the margin is ``sign (y - value) / s``."""
        return -1.0 if self.kind == "max" else 1.0

    def margin(self, y):
        """Normalized margin of QoI values ``y`` (any shape): positive inside, negative outside."""
        return self.sign * (np.asarray(y, float) - self.value) / self.s

    def as_dict(self) -> dict:
        return {"qoi": self.qoi, "kind": self.kind, "value": float(self.value), "scale": self.s}

    @classmethod
    def from_dict(cls, d) -> "Limit":
        """``{qoi, kind, value, scale?}``, as a model file and a YAML config write it."""
        return cls(str(d["qoi"]), str(d["kind"]), float(d["value"]), None if d.get("scale") is None else float(d["scale"]))


def limits_of(items, where: str) -> list[Limit] | None:
    """Config items as `Limit`s (``None`` stays ``None``); a malformed item is a ``ConfigError``
    naming ``where[i]``."""
    if items is None:
        return None
    out = []
    for i, item in enumerate(items):
        try:
            out.append(Limit.from_dict(item))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ConfigError(f"{where}[{i}]", f"{item!r} is not a limit ({exc})", "{qoi, kind, value, scale?}") from None
    return out


@dataclass(frozen=True)
class Envelope:
    """The QoIs a system reports, in order, and the limits on them."""

    qois: tuple[str, ...]
    limits: tuple[Limit, ...]

    def __post_init__(self):
        if not self.limits:
            raise ConfigError("limits", "an envelope needs at least one limit")
        if len(set(self.qois)) != len(self.qois):
            raise ConfigError("qois", f"names repeat: {list(self.qois)}", "distinct names")
        for lim in self.limits:
            if lim.qoi not in self.qois:
                raise ConfigError(f"limits[{lim.qoi}].qoi", f"{lim.qoi!r} is not a QoI", ", ".join(self.qois))
        object.__setattr__(self, "_index", tuple(self.qois.index(lim.qoi) for lim in self.limits))
        # every limit at once, by Limit.margin's formula: one pass instead of one per limit
        object.__setattr__(self, "_idx", np.array(self._index, int))
        object.__setattr__(self, "_sign", np.array([lim.sign for lim in self.limits]))
        object.__setattr__(self, "_value", np.array([float(lim.value) for lim in self.limits]))
        object.__setattr__(self, "_scale", np.array([lim.s for lim in self.limits]))

    def margins(self, y) -> np.ndarray:
        """Per-limit margins, shape ``(n, n_limits)``, from QoIs of shape ``(n, n_qoi)``."""
        if not (isinstance(y, np.ndarray) and y.ndim == 2 and y.dtype == np.float64):  # (the daemon's own rows pass as they are)
            y = np.atleast_2d(np.asarray(y, float))
        if y.shape[-1] != len(self.qois):
            raise ValueError(f"expected {len(self.qois)} QoIs per row ({', '.join(self.qois)}), got {y.shape[-1]}")
        return self._sign * (y[..., self._idx] - self._value) / self._scale

    def f_hat(self, y) -> np.ndarray:
        """Combined margin ``min_i m_i`` (eq. 3), shape ``(n,)``. NaN QoIs give NaN (``min`` propagates it)."""
        return self.margins(y).min(axis=-1)

    def valid(self, y) -> np.ndarray:
        """Go (True) / no-go (False): ``f_hat >= 0``. A NaN QoI is never valid."""
        f = self.f_hat(y)
        return np.nan_to_num(f, nan=-1.0) >= 0.0

    def reward(self, y) -> np.ndarray:
        """``r = -|f_hat|`` (eq. 11): 0 on the boundary, more negative farther from it."""
        return -np.abs(self.f_hat(y))

    def as_dict(self) -> dict:
        return {"qois": list(self.qois), "limits": [lim.as_dict() for lim in self.limits]}

    @classmethod
    def from_dict(cls, data: dict) -> "Envelope":
        try:
            qois = tuple(str(q) for q in data["qois"])
            limits = tuple(Limit.from_dict(d) for d in data["limits"])
        except KeyError as exc:
            raise ConfigError(str(exc.args[0]), "missing", "qois: [..], limits: [{qoi, kind, value, scale?}]") from None
        return cls(qois, limits)
