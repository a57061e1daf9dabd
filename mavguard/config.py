"""Typed configuration: dataclasses loaded from YAML, validated on load.

A field declares what it accepts with ``option(default, lo=, hi=, choices=, doc=)``; loading
checks types, ranges and unknown keys and raises ``ConfigError`` naming the dotted key and what
is allowed. The daemon's tree lives here; the training problem and the simulator scenario use
the same loader from their own packages.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError


def option(default=dataclasses.MISSING, *, lo=None, hi=None, choices=None, doc: str = "", factory=None):
    """A dataclass field with a documented, checked range."""
    meta = {"lo": lo, "hi": hi, "choices": choices, "doc": doc}
    if factory is not None:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


def _check_scalar(value, typ, key: str):
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"{value!r} is not a boolean", "true, false")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"{value!r} is not an integer", "an integer")
        return value
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(key, f"{value!r} is not a number", "a number")
        return float(value)
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"{value!r} is not a string", "a string")
        return value
    raise TypeError(f"unsupported config type {typ!r} at {key}")


def _convert(value, typ, key: str, source):
    origin = typing.get_origin(typ)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(typ) if a is not type(None)]
        if value is None:
            return None
        return _convert(value, args[0], key, source)
    if dataclasses.is_dataclass(typ):
        return from_mapping(typ, value, prefix=key, source=source)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(key, f"{value!r} is not a list", "a list")
        (arg, *rest) = typing.get_args(typ) or (Any,)
        items = [_convert(v, arg, f"{key}[{i}]", source) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(key, f"{value!r} is not a mapping", "a mapping")
        return dict(value)
    if typ is Any:
        return value
    return _check_scalar(value, typ, key)


def _check_range(value, meta, key: str):
    if value is None:
        return
    lo, hi, choices = meta.get("lo"), meta.get("hi"), meta.get("choices")
    allowed = []
    if choices is not None:
        allowed.append(", ".join(map(str, choices)))
        if value not in choices:
            raise ConfigError(key, f"{value!r} is not one of the choices", allowed[0])
    if lo is not None or hi is not None:
        span = f"{'-inf' if lo is None else lo} .. {'inf' if hi is None else hi}"
        values = value if isinstance(value, (list, tuple)) else [value]
        for v in values:
            if (lo is not None and not v >= lo) or (hi is not None and not v <= hi):  # NaN is out of every range
                raise ConfigError(key, f"{value!r} is out of range", span)


def from_mapping(cls, data, prefix: str = "", source=None):
    """Build dataclass ``cls`` from a mapping, checking every key."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(prefix or "(top level)", f"expected a mapping, got {type(data).__name__}", source=source)
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in fields(cls) if f.init}
    unknown = sorted(set(data) - set(known))
    if unknown:
        key = f"{prefix}.{unknown[0]}" if prefix else str(unknown[0])
        raise ConfigError(key, "unknown key", ", ".join(sorted(known)), source=source)
    kwargs = {}
    for name, f in known.items():
        key = f"{prefix}.{name}" if prefix else name
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(key, "missing", f.metadata.get("doc") or None, source=source)
            continue
        try:
            value = _convert(data[name], hints[name], key, source)
            _check_range(value, f.metadata, key)
        except ConfigError as exc:
            if exc.source is None and source is not None:
                raise ConfigError(exc.key, exc.problem, exc.allowed, source) from None
            raise
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        key = f"{prefix}.{exc.key}" if prefix and not exc.key.startswith(prefix) else exc.key
        raise ConfigError(key, exc.problem, exc.allowed, source) from None


def to_mapping(obj) -> dict:
    """A config dataclass as plain YAML/JSON-able data."""
    return dataclasses.asdict(obj)


def load_yaml(path) -> dict:
    """Read a YAML mapping; a syntax error names the file and line."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(str(path), f"cannot read: {exc.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(str(path), f"is not valid YAML{where}: {getattr(exc, 'problem', exc)}") from None
    return {} if data is None else data


def load(cls, path):
    """Load and validate a config dataclass from a YAML file."""
    return from_mapping(cls, load_yaml(path), source=str(path))


# --------------------------------------------------------------------------- the daemon's tree
# Sections the daemon issue fills in keep their names here so config files written now still load.


@dataclass(frozen=True)
class FilterConfig:
    """Setpoint filter (Section V.A, Algorithm 2)."""

    mode: str = option("minimax", choices=("minimax", "paper"), doc="minimax: closest safe candidate; paper: Algorithm 2 literally")
    candidates: int = option(64, lo=1, hi=4096, doc="D: perturbed candidates around a request")
    sigma_alpha: float = option(0.1, lo=0.0, hi=10.0, doc="spread of the candidate perturbations (rad/s)")
    state_perturbations: int = option(8, lo=0, hi=1024, doc="perturbations of the measured state per candidate (worst case)")
    sigma_state: float = option(0.02, lo=0.0, hi=1.0, doc="spread of the state perturbations (rad, rad/s)")
    fallback: str = option("level", choices=("level", "drop"), doc="what to send when nothing is safe")
    max_attitude_age_s: float = option(0.2, lo=0.0, hi=10.0, doc="older attitude is stale: no setpoint is checked against it")


@dataclass(frozen=True)
class DetectorConfig:
    """Fault detection (Section V.B, eq. 16–17)."""

    calibration_inputs: int = option(300, lo=1, hi=100000, doc="N: armed inputs used to recalibrate the cutoff")
    k_sigma: float = option(3.0, lo=0.0, hi=100.0, doc="d_e = k * sigma_err")
    debounce: int = option(3, lo=1, hi=1000, doc="consecutive exceedances before an alarm")


@dataclass(frozen=True)
class DaemonConfig:
    """The whole daemon configuration (``config/daemon.yaml``)."""

    filter: FilterConfig = option(factory=FilterConfig)
    detector: DetectorConfig = option(factory=DetectorConfig)
