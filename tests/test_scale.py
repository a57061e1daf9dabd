"""Runs in flight (issue 15) without a cluster: one run in flight is the sequential fit, batched
proposals, retries and failure records, the journal, the simulator's folder travelling with a run.

The simulators are real external commands (`write_sim`) written to a temporary folder; what each
call does is set by that folder's ``behaviour.json`` keyed by the call's number (each call claims
the next free number in ``calls/``), so a test can make exactly the second call fail.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mavguard.model import load_model
from training.algorithm1 import TrainConfig, run
from training.cli import main
from training.journal import Journal, JournalError
from training.problem_spec import load_problem
from training.problems import get_problem
from training.samplers import SAMPLERS, make_sampler

#: The tests judged by the wall clock (a run timeout, a hang, a driver killed mid-fit) are marked
#: `realtime` one by one (`pytest -m realtime` selects them); the rest are seeded loops, journals, commands.
realtime = pytest.mark.realtime

SIM = r'''
"""Test simulator: a 2-segment bar; behaviour.json says what call number k does."""
import json, os, signal, sys, time
req = json.load(sys.stdin)
e1, e2 = req["input"]
here = os.path.dirname(os.path.abspath(__file__))
cfg = json.load(open(os.path.join(here, "behaviour.json")))
os.makedirs(os.path.join(here, "calls"), exist_ok=True)
k = 0
while True:
    try:
        os.close(os.open(os.path.join(here, "calls", str(k)), os.O_CREAT | os.O_EXCL))
        break
    except FileExistsError:
        k += 1
act = cfg.get(str(k), "ok")
if act == "raise":
    sys.exit("a transient failure")
if act == "hang":
    with open(os.path.join(here, "hang_started"), "w") as f:
        f.write(repr(time.time()))
    time.sleep(cfg["hang_s"])
if act == "kill_worker":
    started = os.path.join(here, "hang_started")
    if "kill_after_hang_s" in cfg and os.path.exists(started):  # not before the hung run's timeout is due
        time.sleep(max(0.0, float(open(started).read()) + cfg["kill_after_hang_s"] - time.time()))
    os.kill(os.getppid(), signal.SIGKILL)
    time.sleep(5)
if e1 >= cfg.get("always_fail_at_E1", 99.0):
    sys.exit("E1 too stiff: this simulator always fails here")
time.sleep(cfg.get("sleep_s", 0.0))
json.dump({"qois": [0.5 / e1 + 0.5 / e2], "cost": 1.0}, sys.stdout)
'''

YAML = """name: sim_bar
inputs:
  - {name: E1, lower: 1.0, upper: 10.0}
  - {name: E2, lower: 1.0, upper: 10.0}
qois: [u]
limits:
  - {qoi: u, kind: max, value: 0.2}
simulator:
  command: [python3, sim.py]
  timeout_s: TIMEOUT
"""


def write_sim(folder: Path, behaviour: dict | None = None, timeout_s: float = 60.0) -> Path:
    """A YAML problem and its external-command simulator in ``folder``; returns the YAML's path."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "sim.py").write_text(SIM)
    (folder / "behaviour.json").write_text(json.dumps(behaviour or {}))
    path = folder / "problem.yaml"
    path.write_text(YAML.replace("TIMEOUT", repr(timeout_s)))
    return path


def calls(folder: Path) -> int:
    d = folder / "calls"
    return len(list(d.iterdir())) if d.exists() else 0


def fingerprint(history) -> str:
    """The runs of a loop as the reference below was recorded: inputs, tolerances, margins, refits."""
    X, F, E, _ = history.arrays()
    doc = {"x_unit": X.round(12).tolist(), "eps": E.round(12).tolist(),
           "f_hat": np.nan_to_num(F, nan=-99).round(12).tolist(),
           "refits": [[int(a), round(float(b), 12), round(float(c), 12)] for a, b, c in history.refits]}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:20]


#: Each sampler's 24-run loop (seed 3, pool 3000, check set 300), recorded with the lock-step loop
#: before runs were kept in flight: one run in flight must reproduce it exactly.
SEQUENTIAL_REFERENCE = {
    "bar2/basudhar_missoum": "d4ca7538900ad182e539",
    "quadrotor/basudhar_missoum": "cb28322a80ef81ed2f5e",
    "bar2/gp_straddle": "34e431e8d0dd1a699e7a",
    "quadrotor/gp_straddle": "b5c2502093a4ce8c5c64",
    "bar2/greedy": "e8f3ad677a3b6ba2c8fd",
    "quadrotor/greedy": "2a4c37818cf1da4b5524",
    "bar2/greedy_ac": "f7ff5ecdbf8895d325a4",
    "quadrotor/greedy_ac": "d5df7cf0c14f612c44b2",
    "bar2/random": "6dd76ba16e0f982ba923",
    "quadrotor/random": "642f939804682b32ce53",
    "bar2/sac": "722c35599835fdd9bcf4",
    "quadrotor/sac": "af9b2cf087a120eebe5a",
    "bar2/sac_paper": "b99dc8b4ffdd754ff810",
    "quadrotor/sac_paper": "30d762cd1afc07a7a006",
    "bar2/skactiveml_us": "2670347ed44c7bbb478f",
    "quadrotor/skactiveml_us": "63d1e2751bfa290fbf19",
}
SMALL = dict(budget_runs=24, pool_size=3000, check_size=300)


@pytest.mark.slow
@pytest.mark.parametrize("key", sorted(SEQUENTIAL_REFERENCE))
def test_one_run_in_flight_is_the_recorded_sequential_loop(key):
    problem, sampler = key.split("/")
    if sampler not in SAMPLERS:
        pytest.skip(f"{sampler} is not registered")
    res = run(get_problem(problem), make_sampler(sampler), TrainConfig(**SMALL, batch=1), seed=3)
    assert fingerprint(res.history) == SEQUENTIAL_REFERENCE[key]


@pytest.mark.parametrize("sampler", ["sac", "sac_paper", "greedy", "basudhar_missoum", "gp_straddle", "random"])
def test_eight_in_flight_propose_distinct_inputs_and_are_deterministic_in_process(sampler):
    bar2 = get_problem("bar2")
    cfg = TrainConfig(**SMALL, batch=8, sampler_convergence=False)  # basudhar_missoum's own rule would stop it early
    a = run(bar2, make_sampler(sampler), cfg, seed=5)
    b = run(bar2, make_sampler(sampler), cfg, seed=5)
    X = np.asarray(a.history.x_unit)
    assert len(X) == 24 and len(np.unique(X, axis=0)) == 24
    assert fingerprint(a.history) == fingerprint(b.history)
    seq = run(bar2, make_sampler(sampler), TrainConfig(**SMALL, batch=1, sampler_convergence=False), seed=5)
    if sampler != "random":  # random ignores what is pending, and draws the same inputs either way
        assert fingerprint(a.history) != fingerprint(seq.history)


def test_greedy_batch_spreads_away_from_pending_runs():
    from training.baselines import greedy_pick
    from training.sampler import pending_radius

    bar2 = get_problem("bar2")
    res = run(bar2, make_sampler("greedy"), TrainConfig(**SMALL), seed=1)  # a fitted classifier in res
    from training.algorithm1 import Context
    from training.pool import CandidatePool

    ctx = Context(2, CandidatePool(2, 3000, np.random.default_rng(0)), np.random.default_rng(1), 0.05,
                  classifier=res.classifier, runs=24, n_classes_seen=2)
    lone = greedy_pick(ctx, 1, None)[0]
    picks = greedy_pick(ctx, 4, lone[None, :])
    r = pending_radius(24 + 1 + 4, 2)
    for p in picks:
        assert np.linalg.norm(p - lone) >= r


def _fit_json(capsys, argv) -> dict:
    assert main(argv + ["--json"]) == 0
    return json.loads(capsys.readouterr().out)


@realtime  # a run that hangs past its command's 1 s timeout
def test_runs_that_raise_or_hang_are_retried_and_the_hopeless_one_is_recorded(tmp_path, capsys):
    folder = tmp_path / "sim"
    behaviour = {"1": "raise", "3": "hang", "hang_s": 30, "always_fail_at_E1": 9.0}
    yaml = write_sim(folder, behaviour, timeout_s=1.0)
    doc = _fit_json(capsys, ["fit", "--problem", str(yaml), "--sampler", "random", "--budget", "20", "--seed", "4",
                             "--retries", "1", "--out", str(tmp_path / "m.mgm")])
    failed = doc["failed_runs"]
    assert failed, "seed 4 draws inputs with E1 >= 9: pick another seed if this changes"
    assert all(f["a"][0] >= 9.0 and f["attempts"] == 2 and "always fails here" in f["error"] for f in failed)
    assert doc["runs"] == 20 - len(failed)  # failed runs count towards the budget and are not training data
    meta = load_model(tmp_path / "m.mgm").meta
    assert meta["failed_runs"] == failed and meta["runs"] == doc["runs"]
    journal = [json.loads(line) for line in (tmp_path / "m.mgm.journal.jsonl").read_text().splitlines()[1:]]
    assert sorted(e["index"] for e in journal) == list(range(20))
    retried = {e["index"]: e["attempts"] for e in journal if e["status"] == "ok" and e["attempts"] > 1}
    assert len(retried) == 2  # call 1 raised, call 3 hung past the command's timeout: both succeeded the next time
    assert calls(folder) == 20 + len(failed) + 2


def test_a_fit_whose_runs_all_fail_says_so_and_writes_no_model(tmp_path, capsys):
    yaml = write_sim(tmp_path / "sim", {"always_fail_at_E1": 0.0})  # E1 >= 1 everywhere: every call fails
    out = tmp_path / "m.mgm"
    assert main(["fit", "--problem", str(yaml), "--sampler", "random", "--budget", "4", "--seed", "4",
                 "--retries", "0", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("mavguard-train: error: only 0 of the budget's 4 runs returned a result"), err
    assert not out.exists()
    assert calls(tmp_path / "sim") == 4


def test_the_same_command_after_a_finished_fit_reruns_nothing(tmp_path, capsys):
    folder = tmp_path / "sim"
    yaml = write_sim(folder)

    def argv(out, *more):
        return ["fit", "--problem", str(yaml), "--sampler", "greedy", "--budget", "14", "--out", str(tmp_path / out), *more]

    first = _fit_json(capsys, argv("m.mgm"))
    again = _fit_json(capsys, argv("m.mgm"))
    assert calls(folder) == 14
    assert first["replayed_runs"] == 0 and again["replayed_runs"] == 14
    _fit_json(capsys, argv("m.mgm", "--fresh"))  # --fresh: the journal is dropped, every run runs again
    assert calls(folder) == 28


def test_a_journal_of_another_fit_is_refused(tmp_path):
    path = tmp_path / "j.jsonl"
    Journal(path, {"seed": 1})
    Journal(path, {"seed": 1})  # the same fit reopens it
    with pytest.raises(JournalError, match=r"written for another fit \(differs in seed\)"):
        Journal(path, {"seed": 2})


def test_a_journal_is_the_same_fit_whatever_its_sign_gate_or_critic_iterations(tmp_path):
    """The gate and the shipped critic are fitted once every run is in: another k, sure_k or critic
    iteration cap, or a journal from before the setting existed, holds the same runs; any other
    training setting is another fit."""
    path = tmp_path / "j.jsonl"
    Journal(path, {"seed": 1, "train_config": {"pool_size": 5, "sign_gate": True}})  # as written before sign_gate_k
    Journal(path, {"seed": 1, "train_config": {"pool_size": 5, "sign_gate": True, "sign_gate_k": 4.0}})
    Journal(path, {"seed": 1, "train_config": {"pool_size": 5, "sign_gate": False, "sign_gate_k": 2.0}})
    Journal(path, {"seed": 1, "train_config": {"pool_size": 5, "sign_gate": True, "sign_gate_k": 4.0,
                                               "sign_gate_sure_k": 10.0}})  # as written since sure_k
    Journal(path, {"seed": 1, "train_config": {"pool_size": 5, "sign_gate": True, "sign_gate_k": 4.0,
                                               "sign_gate_sure_k": 10.0, "critic_iters": 200}})
    with pytest.raises(JournalError, match=r"differs in train_config"):
        Journal(path, {"seed": 1, "train_config": {"pool_size": 6, "sign_gate": True, "sign_gate_k": 4.0}})


def test_a_line_cut_short_by_a_kill_is_dropped(tmp_path):
    path = tmp_path / "j.jsonl"
    j = Journal(path, {"seed": 1})
    j.append({"index": 0, "status": "ok"})
    with open(path, "a") as f:
        f.write('{"index": 1, "stat')
    again = Journal(path, {"seed": 1})
    assert [e["index"] for e in again.entries] == [0]
    again.append({"index": 1, "status": "ok"})
    assert [e["index"] for e in Journal(path, {"seed": 1}).entries] == [0, 1]


def test_the_command_folder_travels_with_the_simulator(tmp_path):
    yaml = write_sim(tmp_path / "sim")
    sim = load_problem(yaml).simulator
    blob = pickle.dumps(sim)
    shutil.move(tmp_path / "sim", tmp_path / "gone")  # a worker without the folder at that path
    y, cost = pickle.loads(blob).run_one(np.array([2.0, 4.0]), 0.05)
    assert y.tolist() == [0.5 / 2.0 + 0.5 / 4.0] and cost == 1.0
    assert not (tmp_path / "sim").exists()


def test_a_relative_yaml_path_runs_its_command_from_any_working_directory(tmp_path, monkeypatch):
    write_sim(tmp_path / "proj" / "sim")
    monkeypatch.chdir(tmp_path / "proj")
    sim = load_problem("sim/problem.yaml").simulator
    monkeypatch.chdir(tmp_path)  # a worker started elsewhere
    y, _ = sim.run_one(np.array([5.0, 5.0]), 0.05)
    assert y.tolist() == [0.2]


def _kill_when(journal: Path, lines: int, proc: subprocess.Popen, limit_s: float = 240.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit_s:
        if journal.exists() and len(journal.read_text().splitlines()) >= lines + 1:  # + the header
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            return
        if proc.poll() is not None:
            pytest.fail(f"the fit ended before {lines} runs were journaled")
        time.sleep(0.05)
    pytest.fail("the journal did not grow")


@realtime  # the driver is killed once the journal has 7 runs, each run 0.2 s
@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.parametrize("executor, batch", [(None, 1), ("local:2", 3)])
def test_a_killed_driver_resumes_without_rerunning_a_finished_run(tmp_path, capsys, executor, batch):
    folder = tmp_path / "sim"
    yaml = write_sim(folder, {"sleep_s": 0.2})

    def argv(out):
        return (["fit", "--problem", str(yaml), "--sampler", "sac", "--budget", "16", "--seed", "2", "--batch", str(batch),
                 "--out", str(tmp_path / out)] + (["--executor", executor] if executor else []))

    journal = tmp_path / "m.mgm.journal.jsonl"
    proc = subprocess.Popen([sys.executable, "-m", "training.cli"] + argv("m.mgm"), start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _kill_when(journal, 7, proc)  # the driver and its worker processes, mid-training
    journaled = len(journal.read_text().splitlines()) - 1
    before = calls(folder)
    assert not (tmp_path / "m.mgm").exists() and 7 <= journaled < 16
    doc = _fit_json(capsys, argv("m.mgm"))
    assert doc["replayed_runs"] == journaled and doc["runs"] == 16
    assert calls(folder) - before == 16 - journaled  # only the runs that had not finished ran again
    if batch == 1:  # runs finish in the order they were proposed in: the resumed fit is the uninterrupted one
        _fit_json(capsys, argv("whole.mgm"))
        resumed, whole = load_model(tmp_path / "m.mgm"), load_model(tmp_path / "whole.mgm")
        assert resumed.svm.dual_coef.tolist() == whole.svm.dual_coef.tolist()
        assert resumed.svm.support_vectors.tolist() == whole.svm.support_vectors.tolist()
        assert resumed.critic.critics[0][0][0].tolist() == whole.critic.critics[0][0][0].tolist()
