"""The benchmark problems of the paper's Section VII, with noise-free truths and noisy runs.

The paper gives the functions but not the domains; ours (DESIGN.md, "Benchmark problems") are
chosen so each class holds a fair share. A run models an imprecise simulator as the paper does
(Section VII.A): each QoI comes back as ``y_i + w_i``, ``w_i ~ N(0, (sigma0 * y_i)^2)`` with
``sigma0 = eps``, and costs more the tighter its tolerance (``cost_of``).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from mavguard.box import InputBox
from mavguard.envelope import Envelope, Limit
from mavguard.errors import ConfigError
from mavguard.kinematics import euler_rates_to_body

from .problem import COST_MODELS, Problem, RunResult, cost_of
from .problem_spec import load_problem


class NoisyAnalytic:
    """The paper's imprecise simulator around a noise-free QoI function (Section VII.A)."""

    def __init__(self, qoi_fn: Callable[[np.ndarray], np.ndarray], cost_model: str = "monte_carlo", eps_ref: float = 0.05):
        self.qoi_fn = qoi_fn
        self.cost_model = cost_model
        self.eps_ref = eps_ref

    def run(self, a, eps, rng: np.random.Generator) -> RunResult:
        a = np.atleast_2d(np.asarray(a, float))
        eps = np.broadcast_to(np.asarray(eps, float), (a.shape[0],))
        y = self.qoi_fn(a)
        w = rng.standard_normal(y.shape) * (eps[:, None] * np.abs(y))
        return RunResult(y + w, cost_of(eps, self.eps_ref, self.cost_model))


# ------------------------------------------------------------------------------ QoI functions


def bar_displacement(a: np.ndarray) -> np.ndarray:
    """Uniaxial bar of N segments: ``u = F * sum(l_i / E_i)``, ``F = 1``, ``l_i = 1/N``."""
    n = a.shape[1]
    return (np.sum((1.0 / n) / a, axis=1))[:, None]


def nonconvex_f(a: np.ndarray) -> np.ndarray:
    """``sum_n a_(2n-1) - |tan(a_(2n)/2 + 2)|``."""
    return (a[:, 0::2].sum(axis=1) - np.abs(np.tan(a[:, 1::2] / 2.0 + 2.0)).sum(axis=1))[:, None]


def multimodal_f(a: np.ndarray) -> np.ndarray:
    """``(a_1 + 4)(a_2 - 1)/20 - sin(5 a_1 / 2)``."""
    return ((a[:, 0] + 4.0) * (a[:, 1] - 1.0) / 20.0 - np.sin(2.5 * a[:, 0]))[:, None]


def disjoint_f(a: np.ndarray) -> np.ndarray:
    """``prod a_i``."""
    return np.prod(a, axis=1)[:, None]


def quadrotor_qois(a: np.ndarray) -> np.ndarray:
    """QoIs ``[p, phi_dot, theta_dot]`` of ``a = [phi, theta, psi, phi_dot, theta_dot, psi_dot]``."""
    p, _, _ = euler_rates_to_body(a[:, 0], a[:, 1], a[:, 3], a[:, 4], a[:, 5])
    return np.stack([p, a[:, 3], a[:, 4]], axis=1)


def _abs_limits(qoi: str, bound: float) -> tuple[Limit, Limit]:
    return Limit(qoi, "max", bound), Limit(qoi, "min", -bound, scale=bound)


def _builtin(name: str, cost_model: str, eps_ref: float) -> Problem:
    def make(box, env, fn, desc):
        return Problem(name, box, env, NoisyAnalytic(fn, cost_model, eps_ref), truth=fn, description=desc)

    if name in ("bar2", "bar10"):
        n = 2 if name == "bar2" else 10
        u0 = 0.2 if n == 2 else 0.25
        box = InputBox(tuple(f"E{i + 1}" for i in range(n)), (1.0,) * n, (10.0,) * n)
        return make(box, Envelope(("u",), (Limit("u", "max", u0),)), bar_displacement,
                    f"uniaxial bar, {n} segments: u = sum(l_i/E_i) <= {u0}")
    if name == "nonconvex":
        box = InputBox(("a1", "a2"), (0.0, 0.0), (10.0, 10.0))
        return make(box, Envelope(("f",), (Limit("f", "max", 3.0),)), nonconvex_f,
                    "a1 - |tan(a2/2 + 2)| < 3")
    if name == "multimodal":
        box = InputBox(("a1", "a2"), (-4.0, -3.0), (7.0, 8.0))
        return make(box, Envelope(("f",), (Limit("f", "min", 1.0),)), multimodal_f,
                    "(a1 + 4)(a2 - 1)/20 - sin(5 a1/2) > 1")
    if name in ("disjoint2", "disjoint4"):
        n = int(name[-1])
        box = InputBox(tuple(f"a{i + 1}" for i in range(n)), (-3.0,) * n, (3.0,) * n)
        return make(box, Envelope(("prod",), (Limit("prod", "min", 2.0),)), disjoint_f,
                    f"prod(a_1..a_{n}) > 2")
    if name == "quadrotor":
        ang, rate = np.pi / 3, 4.0
        box = InputBox(("phi", "theta", "psi", "phi_dot", "theta_dot", "psi_dot"),
                       (-ang, -ang, -np.pi, -rate, -rate, -rate), (ang, ang, np.pi, rate, rate, rate))
        limits = _abs_limits("p", 3.5) + _abs_limits("phi_dot", 2.5) + _abs_limits("theta_dot", 2.5)
        return make(box, Envelope(("p", "phi_dot", "theta_dot"), limits), quadrotor_qois,
                    "|p| < 3.5, |phi_dot| < 2.5, |theta_dot| < 2.5 rad/s; p = phi_dot - psi_dot sin(theta)")
    raise KeyError(name)


BUILTIN = ("bar2", "bar10", "nonconvex", "multimodal", "disjoint2", "disjoint4", "quadrotor")


def get_problem(name: str, cost_model: str = "monte_carlo", eps_ref: float = 0.05) -> Problem:
    """A built-in problem by name, or a problem described in a YAML file (``problem_spec``)."""
    if cost_model not in COST_MODELS:
        raise ConfigError("cost_model", f"{cost_model!r} is not a cost model", ", ".join(COST_MODELS))
    if not (eps_ref > 0):
        raise ConfigError("noise", f"{eps_ref!r} must be positive", "a number > 0, e.g. 0.05")
    if name in BUILTIN:
        return _builtin(name, cost_model, eps_ref)
    if name.endswith((".yaml", ".yml")):
        return load_problem(name, cost_model=cost_model, eps_ref=eps_ref)
    raise ConfigError("problem", f"{name!r} is neither a built-in problem nor a .yaml file", ", ".join(BUILTIN) + ", PROBLEM.yaml")
