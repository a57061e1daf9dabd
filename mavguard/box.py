"""Input boxes and the map to and from the normalized space ``[-1, 1]^n`` that every learner uses."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ConfigError


def unit_coordinates(a, lo, span):
    """Physical coordinates to the unit box, ``2 (a - lo) / span - 1`` with ``span = hi - lo``: the map
    every learner's input goes through (`InputBox.to_unit`, the selector's paper mode; the compiled
    loops of `mavguard.loops` repeat it once, in a numba function, as numba cannot call this one)."""
    return 2.0 * (a - lo) / span - 1.0


@dataclass(frozen=True)
class InputBox:
    """Per-dimension bounds of the input space ``A`` (paper Section II)."""

    names: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]

    def __post_init__(self):
        n = len(self.names)
        if n == 0:
            raise ConfigError("bounds", "an input box needs at least one dimension")
        if len(self.lower) != n or len(self.upper) != n:
            raise ConfigError("bounds", f"{n} names but {len(self.lower)} lower and {len(self.upper)} upper bounds")
        for name, lo, hi in zip(self.names, self.lower, self.upper):
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise ConfigError(f"bounds.{name}", f"[{lo}, {hi}] is not an interval", "finite lower < upper")
        # `to_unit`'s bounds as arrays, made once (the daemon maps points with every sample);
        # read-only. `lo` and `hi` stay fresh arrays: the compiled loops take them, and numba would
        # compile another specialization for a read-only array in the setpoint's path
        lo, span = np.asarray(self.lower, float), np.asarray(self.upper, float) - np.asarray(self.lower, float)
        for attr, arr in (("_lo", lo), ("_span", span)):
            arr.flags.writeable = False
            object.__setattr__(self, attr, arr)

    @property
    def dim(self) -> int:
        return len(self.names)

    @property
    def lo(self) -> np.ndarray:
        return np.asarray(self.lower, float)

    @property
    def hi(self) -> np.ndarray:
        return np.asarray(self.upper, float)

    def to_unit(self, a) -> np.ndarray:
        """Physical inputs → ``[-1, 1]^n`` (affine; points outside the box map outside)."""
        return unit_coordinates(np.asarray(a, float), self._lo, self._span)

    def from_unit(self, x) -> np.ndarray:
        """``[-1, 1]^n`` → physical inputs."""
        x = np.asarray(x, float)
        return self.lo + (x + 1.0) * 0.5 * (self.hi - self.lo)

    def contains(self, a, tol: float = 0.0) -> np.ndarray:
        """Whether each row lies inside the box (with a relative tolerance on the unit scale)."""
        x = np.atleast_2d(self.to_unit(a))
        return np.all(np.abs(x) <= 1.0 + tol, axis=-1)

    def contains_row(self, row) -> bool:
        """`contains` of one input given as Python floats, on floats (a live health sample's row:
        a fresh array and numpy's calls cost more than the arithmetic); the same operations, so the
        same answer."""
        return all(abs(unit_coordinates(v, lo, hi - lo)) <= 1.0 for v, lo, hi in zip(row, self.lower, self.upper))

    def uniform(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` uniform physical inputs, shape ``(n, dim)``."""
        return self.from_unit(rng.uniform(-1.0, 1.0, size=(n, self.dim)))

    def as_dict(self) -> dict:
        return {"names": list(self.names), "lower": [float(v) for v in self.lower], "upper": [float(v) for v in self.upper]}

    @classmethod
    def from_dict(cls, data: dict) -> "InputBox":
        return cls(tuple(data["names"]), tuple(float(v) for v in data["lower"]), tuple(float(v) for v in data["upper"]))
