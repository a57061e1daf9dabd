"""Shared fixtures: a small trained quadrotor envelope model and free loopback ports.

The model builder stands in for ``mavguard-train fit`` where a test only needs *a* model file: an
RBF SVM on a few hundred uniform quadrotor inputs labelled by the noise-free truth, and a small MLP
critic fitted to the true reward ``-|f_hat|``, both in the normalized input space. Seeded, so every
run builds the same model.
"""

from __future__ import annotations

import os
import socket
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from filelock import FileLock
from hypothesis import settings

from mavguard.ports import PortPicker, below_ephemeral

# the same examples on every run: a property test that fails must fail again, not flake
settings.register_profile("mavguard", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("mavguard")


def build_quadrotor_model(path, seed: int = 0, n_near: int = 1000, n_uniform: int = 800, n_critic: int = 4000,
                          critic_epochs: int = 200):
    """Fit and save a quadrotor ``EnvelopeModel``; returns the model (also written to ``path``).

    The SVM's training set is part uniform and part near the boundary (``|f_hat| < 0.1``), as an
    active sampler would choose it; the critic is a 64x64 ReLU MLP fitted to ``-|f_hat|``.
    """
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.neural_network import MLPRegressor
    from sklearn.svm import SVC

    from mavguard.model import CriticParams, EnvelopeModel, SVMParams, save_model
    from training.problems import get_problem

    problem = get_problem("quadrotor")
    box = problem.box
    rng = np.random.default_rng(seed)
    pool = box.uniform(40 * n_near, rng)
    near = pool[np.abs(problem.true_margin(pool)) < 0.1][:n_near]
    a = np.vstack([near, box.uniform(n_uniform, rng)])
    labels = np.where(problem.true_valid(a), 1, -1)
    svc = SVC(kernel="rbf", C=1000.0, gamma=0.5).fit(box.to_unit(a), labels)

    a_c = box.uniform(n_critic, rng)
    r_c = -np.abs(problem.true_margin(a_c))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        mlp = MLPRegressor(hidden_layer_sizes=(64, 64), activation="relu", max_iter=critic_epochs, batch_size=200,
                           random_state=seed, learning_rate_init=2e-3, tol=0.0,
                           n_iter_no_change=10**6).fit(box.to_unit(a_c), r_c)
    layers = [(np.asarray(w, float).T.copy(), np.asarray(b, float).copy()) for w, b in zip(mlp.coefs_, mlp.intercepts_)]
    critic = CriticParams([layers], activation="relu")

    a_v = box.uniform(2000, rng)
    err = np.abs(critic.reward(box.to_unit(a_v)) - (-np.abs(problem.true_margin(a_v))))
    stats = {"mean_weighted_err": float(err.mean()), "sigma_err": float(err.std()),
             "r_err_max": float(err.max()), "n": int(err.size)}
    model = EnvelopeModel(box, problem.envelope, SVMParams.from_sklearn(svc), critic, stats,
                          {"problem": "quadrotor", "sampler": "test-fixture", "seed": seed, "runs": int(len(a))})
    save_model(model, path)
    return model


#: Bump when build_quadrotor_model or the model file format changes, so a cached model file is rebuilt.
MODEL_BUILDER_VERSION = 3


#: The CPU-bound test files of make test that take a quarter of a minute or more, longest first
#: (their spans on one worker at load ~2 on 2 cores, Dec 2026: test_trainer 102 s, test_bench 85 s,
#: test_refine 50 s ... test_distill 12 s): pytest-xdist hands whole files to its workers in this order,
#: the next to whichever worker is nearly done (`make test`), so the short files that follow fill in at
#: the end and no long file left to the end keeps one worker busy while the other idles.
LONGEST_FIRST = ("test_trainer.py", "test_bench.py", "test_refine.py", "test_cli_train.py", "test_scale.py",
                 "test_model_file.py", "test_replay.py", "test_cli_problems.py", "test_daemon_lockstep.py",
                 "test_selector.py", "test_sign_gate.py", "test_sac.py", "test_anchors.py", "test_detection_flights.py",
                 "test_distill.py")


def pytest_configure(config):
    # pytest-xdist >= 3.6 queues files by their number of tests unless told not to, which would put
    # the many small parametrized files first and a long file of few tests (test_bench.py) last
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order


def _machine_lock(config, name: str) -> FileLock:
    """A lock held across pytest's processes on this machine (``make test`` runs the suite on
    pytest-xdist workers), for what is built once and shared through a cache on disk. In pytest's
    cache directory, or the system's temporary one when the cache plugin is off (``-p no:cacheprovider``)."""
    cache = getattr(config, "cache", None)
    where = cache.mkdir("mavguard-locks") if cache is not None else Path(tempfile.gettempdir())
    return FileLock(str(where / f"mavguard-{name}.lock"))


@pytest.fixture(scope="session", autouse=True)
def compiled_loops(pytestconfig):
    """The selector's compiled loops (mavguard.loops), built (or loaded from numba's cache) once
    before any test runs: a daemon a test starts in a subprocess then loads them from the cache
    at its start instead of compiling them for seconds. One process compiles while the others
    wait, then load what it wrote."""
    from mavguard import loops

    with _machine_lock(pytestconfig, "numba-loops"):
        loops.warm()


@pytest.fixture(scope="session")
def quadrotor_model_file(request):
    """Path of a seeded quadrotor model file.

    Built once per machine and kept in pytest's cache folder (fitting the critic takes about a
    minute on a loaded machine); a damaged or outdated cache entry is rebuilt.
    """
    from mavguard.errors import ModelFileError
    from mavguard.model import load_model

    folder = request.config.cache.mkdir("mavguard-models")
    path = folder / f"quadrotor-v{MODEL_BUILDER_VERSION}-seed0.mgm"
    with _machine_lock(request.config, path.name):  # one process builds it, the others read it
        if path.exists():
            try:
                load_model(path)
                return path
            except ModelFileError:
                path.unlink()
        build_quadrotor_model(path, seed=0)
    return path


@pytest.fixture(scope="session")
def quadrotor_model(quadrotor_model_file):
    """The loaded quadrotor model (as the daemon would load it)."""
    from mavguard.model import load_model

    return load_model(quadrotor_model_file)


@pytest.fixture(scope="session")
def quadrotor_problem():
    from training.problems import get_problem

    return get_problem("quadrotor")


# The tests' ports come from below the kernel's ephemeral range (`mavguard.ports`), one slice per
# pytest-xdist worker, so two workers never hand out the same port.
_PORTS = PortPicker(below_ephemeral(int(os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:] or 0),
                                    int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))))


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now (`mavguard.ports.PortPicker`)."""
    return _PORTS.free(socket.SOCK_DGRAM)


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that nothing is bound to right now (`mavguard.ports.PortPicker`)."""
    return _PORTS.free(socket.SOCK_STREAM)


@pytest.fixture
def udp_port_factory():
    """Call to get a fresh free loopback UDP port."""
    return free_udp_port
