"""What a go/no-go problem is, for the built-in ones (``problems``) and a user's YAML (``problem_spec``).

A `Problem` is an input box, QoIs with limits, a simulator (anything with ``run(a, eps, rng) ->
RunResult``) and, where known, the noise-free truth its misclassification is measured against on a
fixed seeded test set. `cost_of` is the price of a run at a tolerance, in units of one run at
``eps_ref``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable

import numpy as np

from mavguard.box import InputBox
from mavguard.envelope import Envelope
from mavguard.errors import ConfigError

COST_MODELS = ("monte_carlo", "iterative")
TEST_SET_SIZE = 10_000
#: Seed of every built-in problem's fixed test set (a problem's own seed is offset by its name).
TEST_SEED = 20250101


def cost_of(eps, eps_ref: float, model: str) -> np.ndarray:
    """What a run at tolerance ``eps`` costs, in units of one run at ``eps_ref``.

    ``monte_carlo``: ``(eps_ref / eps)^2`` (halving the error takes four times the samples);
    ``iterative``: ``1 + log2(eps_ref / eps)``, floored at 1 (a linearly converging solver).
    """
    eps = np.asarray(eps, float)
    if model == "monte_carlo":
        return (eps_ref / eps) ** 2
    if model == "iterative":
        return np.maximum(1.0, 1.0 + np.log2(eps_ref / eps))
    raise ConfigError("cost_model", f"{model!r} is not a cost model", ", ".join(COST_MODELS))


@dataclass(frozen=True)
class RunResult:
    """What a batch of simulation runs returned: QoIs ``(n, n_qoi)`` and costs ``(n,)``."""

    qois: np.ndarray
    cost: np.ndarray


@dataclass
class Problem:
    """A go/no-go problem: an input box, QoIs with limits, a simulator and (for the built-in ones)
    the noise-free truth that defines the ground truth."""

    name: str
    box: InputBox
    envelope: Envelope
    simulator: object
    """Anything with ``run(a, eps, rng) -> RunResult``."""
    truth: Callable[[np.ndarray], np.ndarray] | None = None
    """Noise-free QoIs ``(n, dim) -> (n, n_qoi)``; ``None`` for a user's simulator without one."""
    test_seed: int = TEST_SEED
    description: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def dim(self) -> int:
        return self.box.dim

    def run(self, a, eps, rng: np.random.Generator) -> RunResult:
        """Noisy simulation runs at tolerances ``eps`` (Algorithm 1, line 10)."""
        return self.simulator.run(a, eps, rng)

    def true_margin(self, a) -> np.ndarray:
        if self.truth is None:
            raise ConfigError(f"problems.{self.name}.truth", "this problem has no noise-free truth", "module:function")
        return self.envelope.f_hat(self.truth(np.atleast_2d(np.asarray(a, float))))

    def true_valid(self, a) -> np.ndarray:
        return np.nan_to_num(self.true_margin(a), nan=-1.0) >= 0.0

    @cached_property
    def test_set(self) -> np.ndarray:
        """The fixed, seeded set of 10,000 uniform inputs misclassification is measured on."""
        rng = np.random.default_rng([self.test_seed, _stable_hash(self.name)])
        return self.box.uniform(TEST_SET_SIZE, rng)

    @cached_property
    def test_labels(self) -> np.ndarray:
        return self.true_valid(self.test_set)

    def valid_share(self) -> float:
        return float(np.mean(self.test_labels))

    def summary(self) -> dict:
        return {
            "name": self.name,
            "dim": self.dim,
            "inputs": self.box.as_dict(),
            "qois": list(self.envelope.qois),
            "limits": [lim.as_dict() for lim in self.envelope.limits],
            "valid_share": None if self.truth is None else round(self.valid_share(), 4),
            "description": self.description,
        }


def _stable_hash(name: str) -> int:
    return int.from_bytes(name.encode()[:8].ljust(8, b"\0"), "little") & 0x7FFFFFFF
