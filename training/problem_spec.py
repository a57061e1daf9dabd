"""A user's own problem, described in YAML: bounds, QoIs, limits and a simulator.

The simulator is first-class: a Python callable (``module:function``) or an external command that
reads one JSON document on stdin and writes one on stdout::

    stdin : {"input": [a_1, ..., a_n], "names": [...], "tolerance": eps}
    stdout: {"qois": [y_1, ..., y_p]}            or {"qois": {...by name...}, "cost": c}

A callable gets ``(a: numpy array (n,), eps: float)`` and returns the same (a list/array of QoIs,
or a dict with ``qois`` and optional ``cost``). The cost of a run is what it reports, else its wall
time in seconds. A crash, a hang past ``timeout_s`` or output that is not that JSON raises
``SimulatorError`` naming the input.

Where a command runs: in its folder (``cwd``, by default the YAML file's folder), resolved to an
absolute path when the YAML is loaded, so a worker whose own working directory is elsewhere still
finds ``python3 my_bar_sim.py``. When that folder does not exist on the worker (another machine,
no shared disk), the run uses a copy of it that travelled with the run: the folder is zipped once on
the driver (up to ``SHIP_LIMIT_BYTES``, without ``__pycache__`` and hidden entries) and unpacked
once per worker machine into its temporary directory. A run may assume its folder's files; it may
not assume the driver's working directory, a shared disk, or that a file it writes is seen by the
driver or by another run.

Example (``config/problems/example_bar.yaml``)::

    name: my_bar
    inputs:
      - {name: E1, lower: 1.0, upper: 10.0}
      - {name: E2, lower: 1.0, upper: 10.0}
    qois: [u]
    limits:
      - {qoi: u, kind: max, value: 0.2}
    simulator:
      command: [python3, my_bar_sim.py]
      timeout_s: 30
    truth: my_package.bar:truth        # optional: noise-free QoIs, for evaluation
"""

from __future__ import annotations

import hashlib
import importlib
import io
import json
import math
import os
import shlex
import shutil
import subprocess
import tempfile
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mavguard.box import InputBox
from mavguard.config import from_mapping, load_yaml, option
from mavguard.envelope import Envelope, Limit
from mavguard.errors import ConfigError, SimulatorError

from .problem import Problem, RunResult, cost_of


@dataclass(frozen=True)
class InputSpec:
    name: str = option(doc="name of the input dimension")
    lower: float = option(doc="lower bound")
    upper: float = option(doc="upper bound")


@dataclass(frozen=True)
class LimitSpec:
    qoi: str = option(doc="QoI this limit bounds")
    kind: str = option(choices=("max", "min"), doc="max: y <= value; min: y >= value")
    value: float = option(doc="the limit")
    scale: float | None = option(None, doc="margin normalization; |value| if omitted")


@dataclass(frozen=True)
class SimulatorSpec:
    python: str | None = option(None, doc="module:function called as f(a, eps)")
    command: list[str] | None = option(None, doc="argv of an external command speaking JSON on stdin/stdout")
    timeout_s: float = option(600.0, lo=0.001, doc="a run longer than this is an error")
    cwd: str | None = option(None, doc="working directory of the command, relative to the YAML file's folder (default: that folder)")


@dataclass(frozen=True)
class ProblemSpec:
    name: str = option(doc="problem name")
    inputs: list[InputSpec] = option(doc="the input box, one entry per dimension")
    qois: list[str] = option(doc="names of the quantities of interest, in the order the simulator returns them")
    limits: list[LimitSpec] = option(doc="limits on the QoIs")
    simulator: SimulatorSpec = option(doc="python: module:function, or command: [argv]")
    truth: str | None = option(None, doc="module:function giving noise-free QoIs (n, dim) -> (n, p), for evaluation")
    cost_model: str = option("reported", choices=("reported", "monte_carlo", "iterative"),
                             doc="reported: the run's own cost (else wall time); or a model of the tolerance")


def _import(spec: str, key: str):
    if ":" not in spec:
        raise ConfigError(key, f"{spec!r} is not module:function", "module:function")
    mod, _, fn = spec.partition(":")
    try:
        return getattr(importlib.import_module(mod), fn)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(key, f"cannot load {spec!r}: {exc}", "an importable module:function") from None


def _parse_output(out, n_qoi: int, qoi_names, a, eps) -> tuple[np.ndarray, float | None]:
    cost = None
    if isinstance(out, dict):
        if "qois" not in out:
            raise SimulatorError(f"simulator output has no 'qois' key (got keys {sorted(out)})", a, eps)
        cost = out.get("cost")
        out = out["qois"]
        if isinstance(out, dict):
            try:
                out = [out[name] for name in qoi_names]
            except KeyError as exc:
                raise SimulatorError(f"simulator output lacks QoI {exc.args[0]!r}", a, eps) from None
    try:
        if out is None or (isinstance(out, (list, tuple)) and any(v is None for v in out)):
            raise TypeError("null QoI")  # numpy would silently turn null into NaN
        y = np.asarray(out, float).reshape(-1)
    except (TypeError, ValueError):
        raise SimulatorError(f"simulator returned {out!r}, not a list of {n_qoi} numbers", a, eps) from None
    if y.shape != (n_qoi,):
        raise SimulatorError(f"simulator returned {y.size} QoIs, expected {n_qoi} ({', '.join(qoi_names)})", a, eps)
    if cost is not None:
        try:
            cost = float(cost)
        except (TypeError, ValueError):
            raise SimulatorError(f"simulator reported cost {cost!r}, not a number", a, eps) from None
        if not math.isfinite(cost) or cost < 0:
            raise SimulatorError(f"simulator reported cost {cost!r}, not a finite number >= 0", a, eps)
    return y, cost


#: A command's folder up to this size (zipped) travels with each run to workers that lack it.
SHIP_LIMIT_BYTES = 16 * 2**20


def _zip_folder(folder: Path) -> bytes | None:
    """The folder's files as a zip (no ``__pycache__``, no hidden entries), ``None`` past the limit."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(folder.rglob("*")):
            rel = path.relative_to(folder)
            if path.is_dir() or any(p.startswith(".") or p == "__pycache__" for p in rel.parts):
                continue
            zf.write(path, rel.as_posix())
            if buf.tell() > SHIP_LIMIT_BYTES:
                return None
    return buf.getvalue()


def _unpacked(bundle: bytes) -> str:
    """Where ``bundle`` is unpacked on this machine (once; concurrent unpackers race harmlessly)."""
    digest = hashlib.sha256(bundle).hexdigest()[:16]
    final = Path(tempfile.gettempdir()) / f"mavguard-sim-{digest}"
    if not final.is_dir():
        staging = Path(tempfile.mkdtemp(prefix=f"mavguard-sim-{digest}-"))
        with zipfile.ZipFile(io.BytesIO(bundle)) as zf:
            for info in zf.infolist():
                zf.extract(info, staging)
                if info.external_attr >> 16:  # zip keeps the mode bits; extract does not restore them
                    os.chmod(staging / info.filename, (info.external_attr >> 16) & 0o777)
        try:
            staging.rename(final)
        except OSError:  # another process got there first
            shutil.rmtree(staging, ignore_errors=True)
    return str(final)


class ExternalSimulator:
    """Runs a user's simulator once per input, as a Python callable or an external command.

    ``workdir`` is the command's folder as an absolute path; pickled (to go to a worker), the
    simulator carries a zip of that folder too (see the module docstring).
    """

    def __init__(self, spec: SimulatorSpec, names, qoi_names, cost_model="reported", eps_ref=0.05, base_dir="."):
        if (spec.python is None) == (spec.command is None):
            raise ConfigError("simulator", "give exactly one of python: or command:", "python: module:function | command: [argv]")
        self.spec = spec
        self.names = list(names)
        self.qoi_names = list(qoi_names)
        self.cost_model = cost_model
        self.eps_ref = eps_ref
        self.base_dir = str(Path(base_dir).resolve())
        self.workdir = str((Path(self.base_dir) / (spec.cwd or ".")).resolve())
        self._bundle = None
        self._fn = _import(spec.python, "simulator.python") if spec.python else None

    def run_one(self, a: np.ndarray, eps: float) -> tuple[np.ndarray, float]:
        t0 = time.perf_counter()
        if self._fn is not None:
            try:
                out = self._fn(np.asarray(a, float), float(eps))
            except Exception as exc:  # a user's code may raise anything; we name the input
                raise SimulatorError(f"simulator {self.spec.python} raised {type(exc).__name__}: {exc}", a, eps) from exc
        else:
            out = self._run_command(a, eps)
        y, cost = _parse_output(out, len(self.qoi_names), self.qoi_names, a, eps)
        if self.cost_model != "reported":
            cost = float(cost_of(eps, self.eps_ref, self.cost_model))
        elif cost is None:
            cost = time.perf_counter() - t0
        return y, cost

    def __getstate__(self):
        state = self.__dict__.copy()
        if self.spec.command is not None and state["_bundle"] is None and Path(self.workdir).is_dir():
            self._bundle = state["_bundle"] = _zip_folder(Path(self.workdir)) or b""  # b"": too large to ship
        return state

    def _folder(self, a, eps) -> str:
        """The command's folder on this machine: its own path, else the copy that came with the run."""
        if Path(self.workdir).is_dir():
            return self.workdir
        if self._bundle:
            return _unpacked(self._bundle)
        raise SimulatorError(f"the simulator's folder {self.workdir} does not exist here and was not shipped "
                             f"(larger than {SHIP_LIMIT_BYTES} bytes zipped): put it at that path on every worker", a, eps)

    def _run_command(self, a, eps):
        request = json.dumps({"input": [float(v) for v in a], "names": self.names, "tolerance": float(eps)})
        argv = self.spec.command
        try:
            proc = subprocess.run(argv, input=request, capture_output=True, text=True, timeout=self.spec.timeout_s,
                                  cwd=self._folder(a, eps))
        except subprocess.TimeoutExpired:
            raise SimulatorError(f"simulator {shlex.join(argv)} hung past its timeout of {self.spec.timeout_s:g} s", a, eps) from None
        except OSError as exc:
            raise SimulatorError(f"cannot start simulator {shlex.join(argv)}: {exc.strerror}", a, eps) from None
        if proc.returncode != 0:
            tail = (proc.stderr or "").strip().splitlines()[-1:] or ["(no stderr)"]
            raise SimulatorError(f"simulator {shlex.join(argv)} exited with status {proc.returncode}: {tail[0][:200]}", a, eps)
        try:
            return json.loads(proc.stdout)
        except json.JSONDecodeError:
            raise SimulatorError(f"simulator {shlex.join(argv)} printed no JSON on stdout: {proc.stdout[:80]!r}", a, eps) from None

    def run(self, a, eps, rng=None) -> RunResult:
        a = np.atleast_2d(np.asarray(a, float))
        eps = np.broadcast_to(np.asarray(eps, float), (a.shape[0],))
        ys, costs = zip(*(self.run_one(ai, ei) for ai, ei in zip(a, eps)))
        return RunResult(np.stack(ys), np.asarray(costs, float))


def _vectorized_truth(fn):
    def truth(a):
        a = np.atleast_2d(a)
        try:
            y = np.asarray(fn(a), float)
            if y.ndim == 2 and y.shape[0] == a.shape[0]:
                return y
        except Exception:  # not vectorized: fall back to one call per row
            pass
        return np.stack([np.asarray(fn(row), float).reshape(-1) for row in a])

    return truth


def load_problem(path, cost_model: str = "monte_carlo", eps_ref: float = 0.05) -> Problem:
    """A ``Problem`` from a YAML file (see the module docstring)."""
    path = Path(path)
    spec = from_mapping(ProblemSpec, load_yaml(path), source=str(path))
    try:
        box = InputBox(tuple(i.name for i in spec.inputs), tuple(i.lower for i in spec.inputs), tuple(i.upper for i in spec.inputs))
        env = Envelope(tuple(spec.qois), tuple(Limit(l.qoi, l.kind, l.value, l.scale) for l in spec.limits))
    except ConfigError as exc:
        raise ConfigError(exc.key, exc.problem, exc.allowed, str(path)) from None
    sim = ExternalSimulator(spec.simulator, box.names, spec.qois, spec.cost_model, eps_ref, base_dir=path.parent)
    truth = _vectorized_truth(_import(spec.truth, "truth")) if spec.truth else None
    return Problem(spec.name, box, env, sim, truth=truth, description=f"user problem from {path}",
                   extra={"source": str(path.resolve())})
