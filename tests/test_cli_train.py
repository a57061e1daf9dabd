"""``mavguard-train fit`` and ``evaluate`` as users and scripts run them: the console script in a
subprocess, its JSON documents (DESIGN.md, "JSON documents"), its human output and its errors."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mavguard.model import load_model
from mavguard.setpoint_filter import LOW_CERTIFIABLE
from mavguard.sign_gate import SIGN_GATE_K, SIGN_GATE_SURE_K
from training.classifier import REGRESSION_SOURCES
from training.samplers import DEFAULT_SAMPLER

pytestmark = pytest.mark.integration

_SCRIPT = Path(sys.executable).parent / "mavguard-train"
CLI = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "training.cli"]
FIT = ["fit", "--problem", "bar2", "--sampler", "sac", "--budget", "30", "--seed", "3"]


def _start(args, cwd) -> subprocess.Popen:
    return subprocess.Popen(CLI + list(args), cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(procs: dict) -> dict:
    out = {}
    for key, p in procs.items():
        stdout, stderr = p.communicate(timeout=240)
        out[key] = subprocess.CompletedProcess(p.args, p.returncode, stdout, stderr)
    return out


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("cli")
    (d / "not_a_model.mgm").write_text("this is a text file\n")
    (d / "a_directory").mkdir()
    return d


ERRORS = {
    # case: (argv, a word the one-line message must contain)
    "unknown problem": (["fit", "--problem", "no_such_problem", "--budget", "5", "--out", "m.mgm"], "no_such_problem"),
    "unknown sampler": (["fit", "--problem", "bar2", "--sampler", "no_such_sampler", "--budget", "5", "--out", "m.mgm"],
                        "no_such_sampler"),
    "negative budget": (["fit", "--problem", "bar2", "--sampler", "random", "--budget", "-5", "--out", "neg.mgm"], "budget"),
    "negative sign gate k": (["fit", "--problem", "bar2", "--sampler", "random", "--budget", "5", "--sign-gate-k", "-1",
                              "--out", "k.mgm"], "sign-gate-k"),
    "sign gate sure k below its k": (["fit", "--problem", "bar2", "--sampler", "random", "--budget", "5",
                                      "--sign-gate-sure-k", "3", "--out", "k.mgm"], "sign-gate-sure-k"),
    "zero threads": (["fit", "--problem", "bar2", "--sampler", "random", "--budget", "5", "--threads", "0", "--out", "t.mgm"],
                     "threads"),
    "zero budget": (["fit", "--problem", "bar2", "--sampler", "random", "--budget", "0", "--out", "zero.mgm"], "budget"),
    "--out is a directory": (["fit", "--problem", "bar2", "--sampler", "random", "--budget", "5", "--out", "a_directory"],
                             "a_directory"),
    "evaluating a non-model file": (["evaluate", "not_a_model.mgm"], "not_a_model.mgm"),
    "bench: unknown sampler": (["bench", "--samplers", "random,nope", "--out", "b"], "nope"),
    "bench: zero seeds": (["bench", "--seeds", "0", "--out", "b"], "seeds"),
}


@pytest.fixture(scope="module")
def runs(workdir) -> dict:
    """The console-script runs of this module, concurrently where they do not depend on each other."""
    procs = {
        "fit A --json": _start(FIT + ["--out", "A.mgm", "--json", "--threads", "2"], workdir),
        "fit B": _start(FIT + ["--out", "B.mgm", "--threads", "1"], workdir),
        "evaluating a non-model file": _start(ERRORS["evaluating a non-model file"][0], workdir),
    }
    done = _finish({"fit A --json": procs.pop("fit A --json")})
    procs["evaluate --json"] = _start(["evaluate", "A.mgm", "--json"], workdir)
    procs["evaluate"] = _start(["evaluate", "A.mgm"], workdir)
    done.update(_finish(procs))
    return done


def _run_in_process(argv, cwd, capsys, monkeypatch) -> subprocess.CompletedProcess:
    """``main(argv)`` as the console script runs it (``sys.exit(main())``); an exception escaping
    ``main`` is what would print a traceback."""
    from training.cli import main

    monkeypatch.chdir(cwd)
    capsys.readouterr()
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse
        rc = exc.code
    except Exception as exc:  # noqa: BLE001 - the point of the test
        pytest.fail(f"{argv}: {type(exc).__name__} escaped main() and would print a traceback: {exc}")
    out = capsys.readouterr()
    return subprocess.CompletedProcess(argv, rc, out.out, out.err)


def _ok(result) -> subprocess.CompletedProcess:
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    return result


# --- fit ---------------------------------------------------------------------------------------


def test_fit_json_carries_the_documented_keys_with_the_right_types(runs, workdir):
    doc = json.loads(_ok(runs["fit A --json"]).stdout)  # exactly one JSON document
    for key in ("model", "problem", "sampler", "seed", "runs", "cost", "misclassification"):
        assert key in doc, key
    assert doc["model"] == "A.mgm" and (workdir / doc["model"]).is_file()
    assert doc["problem"] == "bar2" and doc["sampler"] == "sac"
    assert type(doc["seed"]) is int and doc["seed"] == 3
    assert type(doc["runs"]) is int and doc["runs"] == 30
    assert isinstance(doc["cost"], float) and doc["cost"] > 0
    assert isinstance(doc["misclassification"], float) and 0.0 <= doc["misclassification"] <= 1.0
    assert isinstance(doc["certifiable_share"], float) and 0.0 <= doc["certifiable_share"] <= 1.0
    assert doc["sign_gate"] == {"k": SIGN_GATE_K, "sure_k": SIGN_GATE_SURE_K, "runs": 30, "source": "gp"}  # by default


def test_fit_no_sign_gate_ships_a_model_without_one(workdir, capsys, monkeypatch):
    argv = ["fit", "--problem", "bar2", "--sampler", "random", "--budget", "20", "--no-sign-gate", "--out", "ng.mgm", "--json"]
    doc = json.loads(_ok(_run_in_process(argv, workdir, capsys, monkeypatch)).stdout)
    assert doc["sign_gate"] is None and load_model(workdir / "ng.mgm").gate is None


def test_fit_sign_gate_k_is_the_k_the_file_carries(workdir, capsys, monkeypatch):
    argv = ["fit", "--problem", "bar2", "--sampler", "random", "--budget", "20", "--sign-gate-k", "3.5", "--out", "k35.mgm",
            "--json"]
    doc = json.loads(_ok(_run_in_process(argv, workdir, capsys, monkeypatch)).stdout)
    assert doc["sign_gate"] == {"k": 3.5, "sure_k": SIGN_GATE_SURE_K, "runs": 20, "source": "gp"} and 3.5 != SIGN_GATE_K
    assert load_model(workdir / "k35.mgm").gate.k == 3.5


def test_fit_sign_gate_sure_k_0_ships_a_gate_that_asks_the_critics_bound_everywhere(workdir, capsys, monkeypatch):
    argv = ["fit", "--problem", "bar2", "--sampler", "random", "--budget", "20", "--sign-gate-sure-k", "0", "--out",
            "s0.mgm", "--json"]
    doc = json.loads(_ok(_run_in_process(argv, workdir, capsys, monkeypatch)).stdout)
    gate = load_model(workdir / "s0.mgm").gate
    assert doc["sign_gate"]["sure_k"] is None and gate.sure_k is None and gate.k == SIGN_GATE_K


def test_fit_human_output_mentions_misclassification_and_the_model(runs):
    out = _ok(runs["fit B"]).stdout
    assert "misclassification" in out and "B.mgm" in out
    # A and B are the same fit: B says A's certifiable share, and warns (on stderr) if it is low
    share = json.loads(runs["fit A --json"].stdout)["certifiable_share"]
    assert f"can pass {share:.1%} of the trained box unchanged" in out
    assert f"where its sign gate is sure by {SIGN_GATE_K:g} sd on 30 runs" in out
    assert ("warning: the critic's error bound" in runs["fit B"].stderr) == (share < LOW_CERTIFIABLE)
    with pytest.raises(json.JSONDecodeError):
        json.loads(out)


def test_two_fits_with_the_same_arguments_on_two_threads_and_on_one_write_the_same_model(runs, workdir):
    _ok(runs["fit A --json"]), _ok(runs["fit B"])
    a, b = load_model(workdir / "A.mgm"), load_model(workdir / "B.mgm")
    np.testing.assert_array_equal(a.svm.support_vectors, b.svm.support_vectors)
    np.testing.assert_array_equal(a.svm.dual_coef, b.svm.dual_coef)
    assert a.svm.intercept == b.svm.intercept and a.svm.gamma == b.svm.gamma
    for la, lb in zip(a.critic.critics, b.critic.critics):
        for (wa, ba), (wb, bb) in zip(la, lb):
            np.testing.assert_array_equal(wa, wb)
            np.testing.assert_array_equal(ba, bb)
    a.meta.pop("path"), b.meta.pop("path")
    assert a.meta == b.meta and a.error_stats == b.error_stats


# --- evaluate ----------------------------------------------------------------------------------


def test_evaluate_json_carries_the_documented_keys_and_agrees_with_fit(runs):
    fit_doc = json.loads(_ok(runs["fit A --json"]).stdout)
    doc = json.loads(_ok(runs["evaluate --json"]).stdout)
    for key in ("problem", "sampler", "runs", "cost", "misclassification", "table1"):
        assert key in doc, key
    assert doc["problem"] == "bar2" and doc["sampler"] == "sac"
    assert type(doc["runs"]) is int and doc["runs"] == fit_doc["runs"]
    assert isinstance(doc["cost"], float) and doc["cost"] == fit_doc["cost"]
    assert isinstance(doc["misclassification"], float) and 0.0 <= doc["misclassification"] <= 1.0
    assert doc["misclassification"] == fit_doc["misclassification"]  # same model, same test set
    t1 = doc["table1"]
    for key in ("candidates", "targets"):
        assert isinstance(t1[key], float) and 0.0 <= t1[key] <= 1.0, (key, t1)
    assert doc["classifier"]["kind"] in ("regression", "paper")  # the model's own record of which SVM it ships
    assert doc["classifier"]["kind"] == "paper" or doc["classifier"]["source"] in REGRESSION_SOURCES


def test_evaluate_human_output_mentions_misclassification_and_table1(runs):
    out = _ok(runs["evaluate"]).stdout
    assert "misclassification" in out and "Table 1" in out and "bar2" in out
    assert "classifier: " in out and ("regression '" in out or "label-only SVM" in out)
    assert "of the truly valid candidates pass unchanged (critic bound " in out


# --- errors ------------------------------------------------------------------------------------


def _check_error(result, case):
    _, word = ERRORS[case]
    assert result.returncode not in (0, None), f"{case}: exit {result.returncode}\nstdout: {result.stdout}"
    assert "Traceback" not in result.stderr, f"{case}:\n{result.stderr}"
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    errors = [ln for ln in lines if "error:" in ln]
    assert len(errors) == 1 and word in errors[0], f"{case}:\n{result.stderr}"
    if case != "unknown sampler":  # argparse adds its usage lines before the one message
        assert len(lines) == 1, f"{case}:\n{result.stderr}"


def test_console_script_error_exits_non_zero_with_one_line_and_no_traceback(runs):
    _check_error(runs["evaluating a non-model file"], "evaluating a non-model file")
    assert runs["evaluating a non-model file"].returncode == 2


@pytest.mark.parametrize("case", list(ERRORS))
def test_errors_exit_non_zero_with_one_line_on_stderr_and_no_traceback(workdir, capsys, monkeypatch, case):
    result = _run_in_process(ERRORS[case][0], workdir, capsys, monkeypatch)
    _check_error(result, case)
    out = {"negative budget": "neg.mgm", "zero budget": "zero.mgm", "unknown problem": "m.mgm"}.get(case)
    if out is not None:  # a refused fit writes no model
        assert not (workdir / out).exists()
        assert not list(workdir.glob("*.part"))


def test_bench_json_cells_and_files(workdir, capsys, monkeypatch):
    argv = ["bench", "--problems", "bar2", "--samplers", "random,greedy", "--seeds", "2", "--budget", "20",
            "--jobs", "1", "--small", "--out", "bench", "--json", "--no-reference"]  # checks the outputs, not the fits
    result = _run_in_process(argv, workdir, capsys, monkeypatch)
    assert result.returncode == 0, result.stderr
    doc = json.loads(result.stdout)
    assert doc["default_sampler"] == DEFAULT_SAMPLER and doc["fault_detection"] == []
    assert [(t["sampler"], t["seed"]) for t in doc["table1"]] == [(c["sampler"], c["seed"]) for c in doc["cells"]]
    assert [(c["sampler"], c["seed"]) for c in doc["cells"]] == [("random", 0), ("random", 1), ("greedy", 0), ("greedy", 1)]
    for c in doc["cells"]:
        assert {"problem", "sampler", "seed", "runs", "cost", "misclassification"} <= set(c)
        assert c["problem"] == "bar2" and c["runs"] == 20 and 0.0 <= c["misclassification"] <= 1.0
    assert doc["cells"][0] != doc["cells"][1]  # seeds differ
    summary = (workdir / "bench" / "summary.md").read_text()
    journal = [json.loads(line) for line in (workdir / "bench" / "cells.jsonl").read_text().splitlines()]
    assert sorted(journal, key=lambda c: (c["sampler"] != "random", c["seed"])) == doc["cells"]
    assert "| bar2 | 0.05 | greedy | 2 | 20 |" in summary and (workdir / "bench" / "cells.csv").read_text().count("\n") == 5


def test_a_model_trained_on_a_yaml_problem_evaluates_without_naming_it_again(workdir):
    """The model records the YAML file it was trained on, so `evaluate MODEL` finds the problem."""
    spec = Path(__file__).resolve().parent.parent / "config" / "problems" / "example_bar.yaml"
    if shutil.which("python3") is None:
        pytest.skip("the example's command is `python3`, which is not on PATH")
    fit = subprocess.run(CLI + ["fit", "--problem", str(spec), "--sampler", "random", "--budget", "12", "--seed", "1",
                                "--out", "yaml.mgm", "--json"], cwd=workdir, capture_output=True, text=True, timeout=240)
    assert fit.returncode == 0, fit.stderr
    assert load_model(workdir / "yaml.mgm").meta["problem_source"] == str(spec.resolve())
    ev = subprocess.run(CLI + ["evaluate", "yaml.mgm", "--json"], cwd=workdir, capture_output=True, text=True, timeout=240)
    assert ev.returncode == 0, ev.stderr
    doc = json.loads(ev.stdout)
    assert doc["problem"] == "example_bar"
    assert doc["misclassification"] == json.loads(fit.stdout)["misclassification"]
