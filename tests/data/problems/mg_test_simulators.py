"""Python-callable simulators for tests/test_problem_spec.py (``simulator: {python: mg_test_simulators:...}``).

The test puts this folder on ``sys.path``; the module name is unusual so it cannot shadow anything.
"""

import numpy as np


def bar(a, eps):
    """The 2-segment bar, noise-free, reporting its own cost (as a dict with ``qois`` and ``cost``)."""
    a = np.asarray(a, float)
    return {"qois": [float(np.sum((1.0 / a.size) / a))], "cost": 2.0 + eps}


def bar_plain(a, eps):
    """The same bar returning a bare array of QoIs (cost falls back to wall time or a cost model)."""
    a = np.asarray(a, float)
    return np.array([np.sum((1.0 / a.size) / a)])


def truth(a):
    """Vectorized noise-free truth, (n, dim) -> (n, 1)."""
    a = np.atleast_2d(np.asarray(a, float))
    return (np.sum((1.0 / a.shape[1]) / a, axis=1))[:, None]


def truth_rowwise(a):
    """A truth that only takes one row (n,) and returns a scalar: the loader must call it per row."""
    a = np.asarray(a, float)
    if a.ndim != 1:
        raise ValueError("one row at a time")
    return float(np.sum((1.0 / a.size) / a))


def explode(a, eps):
    """A simulator that fails on purpose."""
    raise FloatingPointError("solver diverged")


def two_qois_by_name(a, eps):
    """QoIs as a mapping by name, in an order different from the YAML's."""
    return {"qois": {"v": float(a[1]), "u": float(a[0])}}
