"""A user's own problem from YAML: external-command and Python-callable simulators, their failures, config errors."""

from __future__ import annotations

import json
import os
import re
import shutil
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from mavguard.errors import ConfigError, SimulatorError
from training.problems import get_problem
from training.problem_spec import load_problem

REPO = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data" / "problems"
EXAMPLE = REPO / "config" / "problems" / "example_bar.yaml"

A = [2.5, 7.25]   # distinctive input values, so the error messages can be matched on them
EPS = 0.01
NAMES_IN_ERROR = re.escape("a=[2.5, 7.25], eps=0.01")

SIM_OK = """
import json, sys
req = json.load(sys.stdin)
if req["names"] != ["x", "y"]:
    sys.exit(3)
x, y = req["input"]
print(json.dumps({"qois": {"t": req["tolerance"], "s": x + 2 * y}, "cost": 1.5}))
"""

SIM_CRASH = """
import sys
sys.stdin.read()
sys.stderr.write("first line\\nboom: negative Jacobian\\n")
sys.exit(1)
"""

SIM_HANG = """
import os, sys, time
with open(sys.argv[1], "w") as fh:
    fh.write(str(os.getpid()))
time.sleep(30)
print('{"qois": [0, 0]}')
"""


def _write_problem(tmp_path, script: str, *, timeout_s=10, extra: str = "", argv_extra=(), name="ext") -> Path:
    """A problem with two inputs x, y in [0, 10] and QoIs s <= 15, t <= 1, simulated by ``script``."""
    (tmp_path / "sim.py").write_text(textwrap.dedent(script))
    argv = [sys.executable, "sim.py", *argv_extra]  # relative: resolved against the YAML's folder
    path = tmp_path / f"{name}.yaml"
    path.write_text(textwrap.dedent(f"""\
        name: {name}
        inputs:
          - {{name: x, lower: 0.0, upper: 10.0}}
          - {{name: y, lower: 0.0, upper: 10.0}}
        qois: [s, t]
        limits:
          - {{qoi: s, kind: max, value: 15.0}}
          - {{qoi: t, kind: max, value: 1.0}}
        simulator:
          command: {json.dumps(argv)}
          timeout_s: {timeout_s}
        """) + extra)
    return path


@pytest.fixture
def elsewhere(tmp_path, monkeypatch):
    """Run from a folder that is not the YAML's, so a relative command must be resolved against the YAML."""
    d = tmp_path / "elsewhere"
    d.mkdir()
    monkeypatch.chdir(d)
    return d


@pytest.fixture
def simulators_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(DATA))
    monkeypatch.delitem(sys.modules, "mg_test_simulators", raising=False)


# ------------------------------------------------------------------------------ external command


@pytest.mark.integration
def test_external_command_round_trip(tmp_path, elsewhere):
    problem = get_problem(str(_write_problem(tmp_path, SIM_OK)))
    assert problem.name == "ext" and problem.dim == 2 and problem.envelope.qois == ("s", "t")
    out = problem.run([A, [1.0, 2.0], [9.0, 4.0]], [EPS, 0.2, 0.5], np.random.default_rng(0))
    # the QoIs came back by name in another order and are put in the YAML's order
    np.testing.assert_allclose(out.qois, [[2.5 + 14.5, EPS], [5.0, 0.2], [17.0, 0.5]])
    np.testing.assert_allclose(out.cost, [1.5, 1.5, 1.5])  # the cost it reported
    np.testing.assert_array_equal(problem.envelope.valid(out.qois), [False, True, False])
    assert problem.truth is None and problem.summary()["valid_share"] is None


@pytest.mark.integration
def test_external_command_cost_model_replaces_reported_cost(tmp_path):
    path = _write_problem(tmp_path, SIM_OK, extra="cost_model: iterative\n")
    problem = get_problem(str(path), eps_ref=0.04)
    out = problem.run([A, A], [0.01, 0.08], np.random.default_rng(0))
    np.testing.assert_allclose(out.cost, [3.0, 1.0])  # 1 + log2(0.04 / 0.01); floored at 1


@pytest.mark.integration
def test_crashing_simulator_names_the_input(tmp_path):
    problem = get_problem(str(_write_problem(tmp_path, SIM_CRASH)))
    with pytest.raises(SimulatorError, match=r"exited with status 1: boom: negative Jacobian.*" + NAMES_IN_ERROR) as info:
        problem.run([A], EPS, np.random.default_rng(0))
    assert info.value.inputs == A
    assert info.value.tolerance == EPS


@pytest.mark.integration
@pytest.mark.timeout(20)  # a safety net only: the simulator's own timeout is 0.5 s, its sleep 30 s
def test_hanging_simulator_is_killed_and_names_the_input(tmp_path):
    pid_file = tmp_path / "pid"
    path = _write_problem(tmp_path, SIM_HANG, timeout_s=0.5, argv_extra=[str(pid_file)])
    problem = get_problem(str(path))
    with pytest.raises(SimulatorError, match=r"hung past its timeout of 0\.5 s.*" + NAMES_IN_ERROR) as info:
        problem.run([A], EPS, np.random.default_rng(0))
    assert info.value.inputs == A
    # the sleeper was killed and reaped, not left running
    pid = int(pid_file.read_text())
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


@pytest.mark.integration
@pytest.mark.parametrize("stdout, match", [
    ("hello, world", r"printed no JSON on stdout: 'hello, world"),
    ("", r"printed no JSON on stdout"),
    ('{"answer": 42}', r"output has no 'qois' key \(got keys \['answer'\]\)"),
    ('{"qois": [1.0]}', r"returned 1 QoIs, expected 2 \(s, t\)"),
    ('{"qois": [1.0, 2.0, 3.0]}', r"returned 3 QoIs, expected 2"),
    ('{"qois": ["many", 2.0]}', r"not a list of 2 numbers"),
    ('{"qois": {"s": 1.0}}', r"lacks QoI 't'"),
    ('{"qois": [1.0, 2.0], "cost": "cheap"}', r"reported cost 'cheap', not a number"),
    ('{"qois": [1.0, 2.0], "cost": -1}', r"reported cost -1.*>= 0"),
    ('{"qois": [1.0, null]}', r"not a list of 2 numbers"),
    ('{"qois": {"s": 1.0, "t": null}}', r"not a list of 2 numbers"),
    ('{"qois": null}', r"not a list of 2 numbers"),
])
def test_garbage_output_names_the_input(tmp_path, stdout, match):
    script = f"import sys\nsys.stdin.read()\nsys.stdout.write({stdout!r})\n"
    problem = get_problem(str(_write_problem(tmp_path, script)))
    with pytest.raises(SimulatorError, match=match + ".*" + NAMES_IN_ERROR) as info:
        problem.run([A], EPS, np.random.default_rng(0))
    assert info.value.inputs == A


@pytest.mark.integration
def test_missing_executable_is_a_simulator_error(tmp_path):
    path = _write_problem(tmp_path, SIM_OK)
    path.write_text(path.read_text().replace(json.dumps(sys.executable), json.dumps(str(tmp_path / "no-such-binary"))))
    with pytest.raises(SimulatorError, match=r"cannot start simulator .*no-such-binary.*" + NAMES_IN_ERROR):
        get_problem(str(path)).run([A], EPS, np.random.default_rng(0))


@pytest.mark.integration
def test_cwd_option_is_used(tmp_path):
    sub = tmp_path / "bin"
    sub.mkdir()
    path = _write_problem(tmp_path, SIM_OK)
    (tmp_path / "sim.py").rename(sub / "sim.py")
    with pytest.raises(SimulatorError, match="exited with status 2"):  # python: can't open file 'sim.py'
        get_problem(str(path)).run([A], EPS, np.random.default_rng(0))
    path.write_text(path.read_text().replace("  timeout_s:", "  cwd: " + str(sub) + "\n  timeout_s:"))
    out = get_problem(str(path)).run([A], EPS, np.random.default_rng(0))
    np.testing.assert_allclose(out.qois, [[17.0, EPS]])


# ------------------------------------------------------------------------------ python callable


def test_python_callable_simulator(simulators_on_path):
    problem = get_problem(str(DATA / "python_bar.yaml"))
    out = problem.run([A, [5.0, 5.0]], [0.01, 0.1], np.random.default_rng(0))
    np.testing.assert_allclose(out.qois, [[0.5 / 2.5 + 0.5 / 7.25], [0.2]])
    np.testing.assert_allclose(out.cost, [2.01, 2.1])  # what it reported
    np.testing.assert_array_equal(problem.envelope.valid(out.qois), [False, True])
    # with a truth, it has a seeded test set and a valid share like bar2's
    assert problem.test_set.shape == (10_000, 2)
    assert problem.valid_share() == pytest.approx(0.447, abs=0.02)


def _python_problem(tmp_path, simulator: str, *, qois="[u]", limits="[{qoi: u, kind: max, value: 0.2}]", extra=""):
    path = tmp_path / "py.yaml"
    path.write_text(textwrap.dedent(f"""\
        name: py
        inputs: [{{name: E1, lower: 1.0, upper: 10.0}}, {{name: E2, lower: 1.0, upper: 10.0}}]
        qois: {qois}
        limits: {limits}
        simulator: {{python: "mg_test_simulators:{simulator}"}}
        """) + extra)
    return path


def test_python_callable_without_reported_cost_uses_wall_time_or_model(tmp_path, simulators_on_path):
    out = get_problem(str(_python_problem(tmp_path, "bar_plain"))).run([A], EPS, np.random.default_rng(0))
    assert out.qois.shape == (1, 1)
    assert 0.0 <= out.cost[0] < 60.0  # wall time in seconds
    path = _python_problem(tmp_path, "bar_plain", extra="cost_model: monte_carlo\n")
    out = get_problem(str(path), eps_ref=0.05).run([A, A], [0.025, 0.05], np.random.default_rng(0))
    np.testing.assert_allclose(out.cost, [4.0, 1.0])


def test_python_callable_qois_by_name(tmp_path, simulators_on_path):
    path = _python_problem(tmp_path, "two_qois_by_name", qois="[u, v]",
                           limits="[{qoi: u, kind: max, value: 5.0}, {qoi: v, kind: min, value: 0.0, scale: 1.0}]")
    out = get_problem(str(path)).run([A], EPS, np.random.default_rng(0))
    np.testing.assert_allclose(out.qois, [A])


def test_python_callable_that_raises_names_the_input(tmp_path, simulators_on_path):
    problem = get_problem(str(_python_problem(tmp_path, "explode")))
    with pytest.raises(SimulatorError, match=r"mg_test_simulators:explode raised FloatingPointError: solver diverged.*" + NAMES_IN_ERROR) as info:
        problem.run([A], EPS, np.random.default_rng(0))
    assert isinstance(info.value.__cause__, FloatingPointError)


def test_row_wise_truth_is_vectorized(tmp_path, simulators_on_path):
    path = _python_problem(tmp_path, "bar", extra="truth: mg_test_simulators:truth_rowwise\n")
    problem = get_problem(str(path))
    a = problem.box.uniform(20, np.random.default_rng(3))
    np.testing.assert_allclose(problem.truth(a)[:, 0], np.sum(0.5 / a, axis=1))
    np.testing.assert_array_equal(problem.true_valid(a), np.sum(0.5 / a, axis=1) <= 0.2)


def test_unimportable_callable_is_a_config_error(tmp_path, simulators_on_path):
    with pytest.raises(ConfigError, match=r"simulator\.python: cannot load 'mg_test_simulators:nope'"):
        get_problem(str(_python_problem(tmp_path, "nope")))
    path = tmp_path / "py2.yaml"
    path.write_text(_python_problem(tmp_path, "bar").read_text().replace("mg_test_simulators:bar", "no_such_module_xyz:f"))
    with pytest.raises(ConfigError, match=r"simulator\.python: cannot load 'no_such_module_xyz:f'.*allowed: an importable module:function"):
        get_problem(str(path))


def test_truth_must_be_module_function(tmp_path, simulators_on_path):
    with pytest.raises(ConfigError, match=r"truth: 'mg_test_simulators\.truth' is not module:function"):
        get_problem(str(_python_problem(tmp_path, "bar", extra="truth: mg_test_simulators.truth\n")))


# ------------------------------------------------------------------------------ config errors

GOOD = {
    "name": "cfg",
    "inputs": [{"name": "x", "lower": 0.0, "upper": 1.0}],
    "qois": ["y"],
    "limits": [{"qoi": "y", "kind": "max", "value": 1.0}],
    "simulator": {"command": ["true"]},
}


def _yaml(tmp_path, **changes) -> Path:
    doc = {**GOOD, **changes}
    doc = {k: v for k, v in doc.items() if v is not None}
    path = tmp_path / "cfg.yaml"
    path.write_text(json.dumps(doc))  # JSON is YAML
    return path


def test_good_spec_loads(tmp_path):
    problem = load_problem(_yaml(tmp_path))
    assert problem.name == "cfg" and problem.box.names == ("x",)


@pytest.mark.parametrize("changes, match", [
    ({"limits": [{"qoi": "y", "kind": "maximum", "value": 1.0}]},
     r"limits\[0\]\.kind: 'maximum' is not one of the choices \(allowed: max, min\)"),
    ({"limits": [{"qoi": "y", "kind": "max"}]}, r"limits\[0\]\.value: missing"),
    ({"limits": [{"qoi": "y", "kind": "max", "value": "high"}]}, r"limits\[0\]\.value: 'high' is not a number"),
    ({"limits": [{"qoi": "y", "kind": "max", "value": 1.0, "scael": 2}]},
     r"limits\[0\]\.scael: unknown key \(allowed: kind, qoi, scale, value\)"),
    ({"limits": [{"qoi": "z", "kind": "max", "value": 1.0}]}, r"'z' is not a QoI \(allowed: y\)"),
    ({"limits": [{"qoi": "y", "kind": "max", "value": 0.0}]}, r"scale: a limit of 0 needs an explicit scale"),
    ({"limits": []}, r"limits: an envelope needs at least one limit"),
    ({"inputs": [{"name": "x", "lower": 0.0}]}, r"inputs\[0\]\.upper: missing"),
    ({"inputs": [{"name": "x", "lower": 2.0, "upper": 1.0}]}, r"bounds\.x: \[2\.0, 1\.0\] is not an interval"),
    ({"simulator": {"command": ["true"], "timeout_s": 0}}, r"simulator\.timeout_s: 0\.0 is out of range \(allowed: 0\.001 \.\. inf\)"),
    ({"simulator": {"command": "true"}}, r"simulator\.command: 'true' is not a list"),
    ({"simulator": {"command": ["true"], "python": "m:f"}}, r"simulator: give exactly one of python: or command:"),
    ({"simulator": {}}, r"simulator: give exactly one of python: or command:"),
    ({"simulator": None}, r"simulator: missing"),
    ({"cost_model": "cheap"}, r"cost_model: 'cheap' is not one of the choices \(allowed: reported, monte_carlo, iterative\)"),
    ({"simulater": {"command": ["true"]}}, r"simulater: unknown key \(allowed: cost_model, inputs, limits, name, qois, simulator, truth\)"),
])
def test_bad_spec_names_key_and_allowed(tmp_path, changes, match):
    with pytest.raises(ConfigError, match=match):
        load_problem(_yaml(tmp_path, **changes))


def test_bad_spec_error_names_the_file(tmp_path):
    path = _yaml(tmp_path, limits=[{"qoi": "y", "kind": "maximum", "value": 1.0}])
    with pytest.raises(ConfigError, match=r"cfg\.yaml: limits\[0\]\.kind") as info:
        get_problem(str(path))
    assert info.value.source == str(path)
    assert info.value.key == "limits[0].kind"


def test_yaml_syntax_error_names_the_line(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("name: broken\ninputs:\n  - {name: x, lower: 0.0, upper: 1.0\nqois: [y]\n")
    with pytest.raises(ConfigError, match=r"broken\.yaml: is not valid YAML at line \d+"):
        get_problem(str(path))


# ------------------------------------------------------------------------------ the shipped example


@pytest.mark.integration
def test_shipped_example_loads_and_runs():
    problem = get_problem(str(EXAMPLE))
    assert problem.name == "example_bar" and problem.dim == 2
    assert problem.valid_share() == pytest.approx(get_problem("bar2").valid_share(), abs=0.03)
    assert problem.valid_share() == pytest.approx(0.447, abs=0.02)
    if shutil.which("python3") is None:
        pytest.skip("the example's command is `python3`, which is not on PATH")
    out = problem.run([[2.0, 4.0]], 0.01, np.random.default_rng(0))
    u = 0.5 / 2.0 + 0.5 / 4.0
    assert out.qois[0, 0] == pytest.approx(u, rel=0.06)  # tolerance 0.01: six standard deviations
    assert out.cost.tolist() == [pytest.approx(25.0)]      # cost_model: monte_carlo, (0.05 / 0.01)^2
