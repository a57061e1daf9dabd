"""Training through a real Dask cluster and a real process pool (issue 15): a ``distributed``
LocalCluster on loopback, two worker processes started in another directory, no mocks.

The simulators are `tests.test_scale`'s external commands; their ``behaviour.json`` makes chosen
calls raise, hang or kill the worker process running them.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from test_scale import SMALL, calls, fingerprint, write_sim
from training.algorithm1 import TrainConfig, run
from training.cli import main
from training.executors import open_executor
from training.problems import get_problem
from training.samplers import make_sampler

distributed = pytest.importorskip("distributed")

pytestmark = [pytest.mark.slow, pytest.mark.integration, pytest.mark.realtime]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A 2-worker LocalCluster whose worker processes start in a directory of their own."""
    elsewhere = tmp_path_factory.mktemp("workers_start_here")
    here = os.getcwd()
    os.chdir(elsewhere)
    try:
        lc = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                      dashboard_address=None)
    finally:
        os.chdir(here)
    with distributed.Client(lc) as client:
        cwds = set(client.run(os.getcwd).values())
    assert cwds == {str(elsewhere)}
    yield "dask://" + lc.scheduler_address.split("://", 1)[1], elsewhere
    lc.close()


def _fit(capsys, argv) -> dict:
    assert main(argv + ["--json"]) == 0
    return json.loads(capsys.readouterr().out)


def _journal(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()[1:]]


def test_a_yaml_problem_with_a_command_trains_through_workers_started_elsewhere(cluster, tmp_path, monkeypatch, capsys):
    address, elsewhere = cluster
    write_sim(tmp_path / "proj" / "sim", {"sleep_s": 0.1})
    monkeypatch.chdir(tmp_path / "proj")  # the YAML named relative to the driver's directory, as a user would
    doc = _fit(capsys, ["fit", "--problem", "sim/problem.yaml", "--executor", address, "--budget", "12", "--out", "m.mgm"])
    assert doc["runs"] == 12 and doc["failed_runs"] == [] and doc["batch"] == 2
    assert calls(tmp_path / "proj" / "sim") == 12
    assert not (elsewhere / "calls").exists()


def test_through_dask_a_killed_worker_is_rerun_and_a_hopeless_run_recorded(cluster, tmp_path, capsys):
    address, _ = cluster
    folder = tmp_path / "sim"
    yaml = write_sim(folder, {"2": "kill_worker", "always_fail_at_E1": 9.0})
    doc = _fit(capsys, ["fit", "--problem", str(yaml), "--executor", address, "--sampler", "random", "--budget", "20",
                        "--seed", "4", "--retries", "1", "--out", str(tmp_path / "m.mgm")])
    failed = doc["failed_runs"]
    assert failed and all(f["a"][0] >= 9.0 and "always fails here" in f["error"] for f in failed)
    assert doc["runs"] + len(failed) == 20
    journal = _journal(tmp_path / "m.mgm.journal.jsonl")
    assert sorted(e["index"] for e in journal) == list(range(20))
    assert calls(folder) >= 20 + len(failed) + 1  # the killed call ran again (Dask rescheduled it)
    with distributed.Client(address.replace("dask://", "tcp://")) as client:
        client.wait_for_workers(2, timeout=60)  # the nanny restarted the killed worker


def test_on_a_process_pool_a_raise_a_hang_and_a_killed_worker_are_retried(tmp_path, capsys):
    folder = tmp_path / "sim"
    # the kill waits until 4 s after the hang began, well after its timeout (2 s), so the hung run's
    # timeout is seen before the pool breaks however fast the other worker reaches call 14 (counting
    # calls alone, at 0.3 s a call, it got there 2.1 s in on a quiet machine, and the test flaked)
    yaml = write_sim(folder, {"1": "raise", "3": "hang", "hang_s": 6, "14": "kill_worker", "kill_after_hang_s": 4.0,
                              "sleep_s": 0.3, "always_fail_at_E1": 9.0})
    doc = _fit(capsys, ["fit", "--problem", str(yaml), "--executor", "local:2", "--sampler", "random", "--budget", "20",
                        "--seed", "4", "--retries", "2", "--run-timeout", "2", "--out", str(tmp_path / "m.mgm")])
    failed = doc["failed_runs"]
    assert failed and all(f["a"][0] >= 9.0 and f["attempts"] == 3 for f in failed)
    assert doc["runs"] + len(failed) == 20
    journal = _journal(tmp_path / "m.mgm.journal.jsonl")
    assert sorted(e["index"] for e in journal) == list(range(20))
    errors = [err for e in journal for err in e["errors"]]
    assert any("a transient failure" in err for err in errors)
    assert any("no result within the run timeout of 2 s" in err for err in errors)
    assert any("the worker process running it died" in err for err in errors)


def test_one_run_in_flight_on_the_cluster_is_the_in_process_fit(cluster):
    address, _ = cluster
    bar2 = get_problem("bar2")
    cfg = TrainConfig(**SMALL, batch=1)
    inline = run(bar2, make_sampler("sac"), cfg, seed=7)
    with open_executor(address) as pool:
        remote = run(bar2, make_sampler("sac"), cfg, seed=7, executor=pool)
        eight = run(bar2, make_sampler("sac"), TrainConfig(**SMALL, batch=8), seed=7, executor=pool)
    assert fingerprint(remote.history) == fingerprint(inline.history)
    assert eight.runs == 24 and eight.history.failed == []


def test_the_bench_fans_its_cells_out_over_the_cluster(cluster):
    from training.bench import Cell, run_bench

    address, _ = cluster
    cells = [Cell("bar2", "random", seed, 12, small=True) for seed in range(3)]  # quick cells: the fan-out is checked, not the fits
    here = run_bench(cells, None)
    there = run_bench(cells, address)
    keys = ("problem", "sampler", "seed", "runs", "cost", "misclassification")
    assert [{k: c[k] for k in keys} for c in there] == [{k: c[k] for k in keys} for c in here]
