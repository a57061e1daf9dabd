"""A reduced ``mavguard-train bench`` (2 problems, every sampler and the GP reference, 2 seeds, a
small budget, ``--small`` cells): its outputs are complete and agree with each other, and a second
run over the same folder recomputes nothing. The goals are measured by the full bench, not here."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from training.bench import REFERENCE
from training.cli import main
from training.samplers import DEFAULT_SAMPLER, SAMPLERS

pytestmark = pytest.mark.integration

PROBLEMS = ("bar2", "multimodal")
BUDGET = 16


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    samplers = sorted(SAMPLERS)
    try:
        SAMPLERS["skactiveml_us"]()
    except Exception:  # the optional package is not installed
        samplers.remove("skactiveml_us")
    argv = ["bench", "--problems", ",".join(PROBLEMS), "--samplers", ",".join(samplers), "--seeds", "2",
            "--budget", str(BUDGET), "--jobs", "1", "--small", "--out", str(out), "--json"]
    return out, samplers, argv


def _run(argv, capsys):
    capsys.readouterr()
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


# The suite's 300 s hang guard is not a timing check: this bench takes about 55 s on a quiet 2-core
# machine and passed 300 s twice under load 9-10 (helpers' training beside it). A hang still fails.
@pytest.mark.timeout(900)
def test_reduced_bench_outputs_are_complete_consistent_and_resumable(bench, capsys):
    out, samplers, argv = bench
    doc = _run(argv, capsys)
    assert {"default_sampler", "cells", "table1", "fault_detection"} <= set(doc)
    assert doc["default_sampler"] == DEFAULT_SAMPLER
    names = samplers + [REFERENCE]
    want = {(p, s, seed) for p in PROBLEMS for s in names for seed in (0, 1)}
    assert {(c["problem"], c["sampler"], c["seed"]) for c in doc["cells"]} == want and len(doc["cells"]) == len(want)
    for c in doc["cells"]:
        assert {"problem", "sampler", "seed", "runs", "cost", "misclassification"} <= set(c)
        assert c["runs"] == BUDGET and 0.0 <= c["misclassification"] <= 1.0
        if c["sampler"] == REFERENCE:
            continue
        assert c["cost_monte_carlo"] > 0 and c["cost_iterative"] >= c["runs"] - 1e-9  # iterative: >= 1 a run
        assert len(c["eps"]) == BUDGET and len(c["critic_err"]) == BUDGET
        assert c["curve"] and c["curve"][-1][0] == BUDGET
        assert c["curve"][-1][1] == pytest.approx(c["cost_monte_carlo"], rel=1e-9)
        assert c["curve"][-1][2] == pytest.approx(c["cost_iterative"], rel=1e-9)
        assert all(r2[0] > r1[0] and r2[1] >= r1[1] for r1, r2 in zip(c["curve"], c["curve"][1:]))
        t = c["table1"]
        assert 0 <= t["no_target"] <= t["n"] and 0.0 <= t["candidates"] <= 1.0
    assert len(doc["table1"]) == sum(1 for c in doc["cells"] if c["sampler"] != REFERENCE)
    # summary: one row per (problem, sampler), its mean that of the cells
    summary = (out / "summary.md").read_text()
    for p in PROBLEMS:
        for s in names:
            mis = np.mean([c["misclassification"] for c in doc["cells"] if (c["problem"], c["sampler"]) == (p, s)])
            assert f"| {p} | 0.05 | {s} | 2 | {BUDGET} | {100 * mis:.2f} ±" in summary, (p, s)
        for fig in ("curves", "noise", "critic", "region"):
            assert (out / f"{fig}-{p}.png").stat().st_size > 1000 and f"({fig}-{p}.png)" in summary
    with open(out / "cells.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(want) and {r["sampler"] for r in rows} == set(names)
    with open(out / "curves.csv") as f:
        assert sum(1 for _ in f) - 1 == sum(len(c["curve"]) for c in doc["cells"])
    # resumable: the journal holds every cell once, and a second run recomputes none of them
    journal = (out / "cells.jsonl").read_text().splitlines()
    assert len(journal) == len(want)
    again = _run(argv, capsys)
    assert (out / "cells.jsonl").read_text().splitlines() == journal
    assert again["cells"] == doc["cells"]
