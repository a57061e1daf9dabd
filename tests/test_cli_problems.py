"""``mavguard-train problems [--json]`` through the installed console script (DESIGN.md "Command line")."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from training.problems import BUILTIN, get_problem

SCRIPT = Path(sys.executable).parent / "mavguard-train"

EXPECTED_SHARE = {
    "bar2": 0.447, "bar10": 0.501, "nonconvex": 0.441, "multimodal": 0.305,
    "disjoint2": 0.221, "disjoint4": 0.252, "quadrotor": 0.365,
}
EXPECTED_DIM = {"bar2": 2, "bar10": 10, "nonconvex": 2, "multimodal": 2, "disjoint2": 2, "disjoint4": 4, "quadrotor": 6}

pytestmark = pytest.mark.integration


def _run(*args) -> subprocess.CompletedProcess:
    if not SCRIPT.exists():
        pytest.fail(f"console script {SCRIPT} is not installed (pip install -e .)")
    return subprocess.run([str(SCRIPT), *args], capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def doc():
    proc = _run("problems", "--json")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)  # exactly one JSON document on stdout


def test_json_lists_the_seven_problems(doc):
    assert set(doc) >= {"problems"}
    rows = doc["problems"]
    assert [r["name"] for r in rows] == list(BUILTIN)
    for r in rows:
        assert {"name", "dim", "valid_share", "limits"} <= set(r)
        assert r["dim"] == EXPECTED_DIM[r["name"]]
        assert r["limits"] and all({"qoi", "kind", "value"} <= set(lim) for lim in r["limits"])


@pytest.mark.parametrize("name", BUILTIN)
def test_json_valid_shares(doc, name):
    row = next(r for r in doc["problems"] if r["name"] == name)
    assert row["valid_share"] == pytest.approx(EXPECTED_SHARE[name], abs=0.02)
    # what the command reports is what the library measures
    assert row["valid_share"] == pytest.approx(get_problem(name).valid_share(), abs=1e-4)


def test_json_limits_are_the_documented_ones(doc):
    lims = {r["name"]: {(l["qoi"], l["kind"], l["value"]) for l in r["limits"]} for r in doc["problems"]}
    assert lims["bar2"] == {("u", "max", 0.2)}
    assert lims["bar10"] == {("u", "max", 0.25)}
    assert lims["nonconvex"] == {("f", "max", 3.0)}
    assert lims["multimodal"] == {("f", "min", 1.0)}
    assert lims["disjoint2"] == lims["disjoint4"] == {("prod", "min", 2.0)}
    assert lims["quadrotor"] == {("p", "max", 3.5), ("p", "min", -3.5), ("phi_dot", "max", 2.5),
                                 ("phi_dot", "min", -2.5), ("theta_dot", "max", 2.5), ("theta_dot", "min", -2.5)}


def test_json_is_the_same_on_a_second_call(doc):
    proc = _run("problems", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == doc  # seeded test sets: same shares every time


def test_human_readable_lists_every_problem():
    proc = _run("problems")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    for name in BUILTIN:
        row = [line for line in lines if line.split() and line.split()[0] == name]
        assert len(row) == 1, (name, proc.stdout)
        share = float(row[0].split()[2])
        assert share == pytest.approx(EXPECTED_SHARE[name], abs=0.02)
    assert "p <= 3.5" in proc.stdout and "prod >= 2" in proc.stdout
    with pytest.raises(json.JSONDecodeError):
        json.loads(proc.stdout)


def test_unknown_command_fails_on_stderr():
    proc = _run("no-such-command")
    assert proc.returncode != 0
    assert "no-such-command" in proc.stderr and proc.stdout == ""
