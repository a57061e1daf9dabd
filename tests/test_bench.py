"""A reduced ``mavguard-train bench`` (2 problems, every sampler and the GP reference, 2 seeds, a
small budget, ``--small`` cells): its outputs are complete and agree with each other, and a second
run over the same folder recomputes nothing. The goals are measured by the full bench, not here."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from training.bench import REFERENCE
from training.problem import cost_of
from training.cli import main
from training.samplers import DEFAULT_SAMPLER, SAMPLERS

pytestmark = pytest.mark.integration

PROBLEMS = ("bar2", "multimodal")
BUDGET = 16
ADAPTIVE = next(s for s in ("sac", "akmcs_cover") if s != DEFAULT_SAMPLER)  # another adaptive sampler: a cost budget stops it


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    samplers = sorted(SAMPLERS)
    try:
        SAMPLERS["skactiveml_us"]()
    except Exception:  # the optional package is not installed
        samplers.remove("skactiveml_us")
    argv = ["bench", "--problems", ",".join(PROBLEMS), "--samplers", ",".join(samplers), "--seeds", "2",
            "--budget", str(BUDGET), "--jobs", "1", "--small", "--out", str(out), "--json", "--no-equal-cost"]
    return out, samplers, argv


def _run(argv, capsys):
    capsys.readouterr()
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


# The suite's 300 s hang guard is not a timing check: this bench took 118-130 s alone on this
# 2-core machine (one process, one thread) and passed 300 s twice under load 9-10. A hang still fails.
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


@pytest.mark.timeout(900)
def test_equal_cost_cells_stop_at_the_defaults_cost_and_the_table_says_where_it_is_worse(tmp_path, capsys):
    argv = ["bench", "--problems", "bar2", "--samplers", f"{DEFAULT_SAMPLER},random,{ADAPTIVE}", "--seeds", "2",
            "--budget", str(BUDGET), "--jobs", "1", "--small", "--out", str(tmp_path), "--json"]
    doc = _run(argv, capsys)
    assert all(c.get("cost_budget") is None and c["runs"] == BUDGET for c in doc["cells"])  # the final-budget cells
    cost = round(float(np.mean([c["cost_monte_carlo"] for c in doc["cells"] if c["sampler"] == DEFAULT_SAMPLER])), 1)
    others = (ADAPTIVE, "random", REFERENCE)
    equal = doc["equal_cost_cells"]
    assert sorted((c["sampler"], c["seed"]) for c in equal) == sorted((s, k) for s in others for k in (0, 1))
    for c in equal:
        assert c["cost_budget"] == cost
        if c["sampler"] in ("random", REFERENCE):  # every run at sigma0 costs 1: C runs
            assert c["runs"] == round(cost) and c["cost_monte_carlo"] == pytest.approx(c["runs"])
        else:  # stopped by the cost budget: the last run took it to C, the one before had not
            spent = np.cumsum(cost_of(np.asarray(c["eps"]), c["noise"], "monte_carlo"))
            assert spent[-1] == pytest.approx(c["cost_monte_carlo"]) and spent[-2] < cost <= spent[-1]
    mean = {s: np.mean([c["misclassification"] for c in equal if c["sampler"] == s]) for s in others}
    final = {s: np.mean([c["misclassification"] for c in doc["cells"] if c["sampler"] == s])
             for s in (DEFAULT_SAMPLER,) + others}
    rows = {r["sampler"]: r for r in doc["equal_cost"]}
    assert set(rows) == set(others)
    summary = (tmp_path / "summary.md").read_text().split(f"## The default (`{DEFAULT_SAMPLER}`) against every other")[1]
    for s in others:
        r = rows[s]
        assert r["equal_cost_misclassification_mean"] == pytest.approx(mean[s])
        assert r["default_as_good_equal_cost"] == (final[DEFAULT_SAMPLER] <= mean[s])
        assert r["default_as_good_final"] == (final[DEFAULT_SAMPLER] <= final[s])
        verdicts = ["yes" if ok else "**no**" for ok in (r["default_as_good_final"], r["default_as_good_equal_cost"])]
        line = next(x for x in summary.splitlines() if x.startswith(f"| bar2 | 0.05 | {s} | "))
        assert line.split(" | ")[6] == verdicts[0] and line.rstrip(" |").split(" | ")[-1] == verdicts[1], line
        assert f"{100 * mean[s]:.2f}" in line
    journal = (tmp_path / "cells.jsonl").read_text().splitlines()
    assert len(journal) == len(doc["cells"]) + len(equal)
    again = _run(argv, capsys)  # resumes: nothing recomputed, the same table
    assert (tmp_path / "cells.jsonl").read_text().splitlines() == journal and again["equal_cost"] == doc["equal_cost"]


def test_equal_cost_cells_give_each_sampler_a_run_budget_that_the_cost_budget_stops():
    from training.equal_cost import equal_cost_cells

    def cell(sampler, seed, cost):
        return {"problem": "bar2", "sampler": sampler, "seed": seed, "budget": 100, "noise": 0.05, "runs": 100,
                "cost_monte_carlo": cost, "small": False}

    cells = ([cell("akmcs_cover", s, c) for s, c in ((0, 60.0), (1, 70.0))]  # the default: C = 65
             + [cell("random", s, 100.0) for s in (0, 1)] + [cell(REFERENCE, s, 100.0) for s in (0, 1)]
             + [cell("sac", s, c) for s, c in ((0, 500.0), (1, 600.0))] + [cell("greedy_ac", s, 50.0) for s in (0, 1)])
    runs = {(c.sampler, c.seed): c.budget for c in equal_cost_cells(cells, "akmcs_cover")}
    assert {c.cost_budget for c in equal_cost_cells(cells, "akmcs_cover")} == {65.0}
    assert runs[("random", 0)] == runs[(REFERENCE, 1)] == 65  # every run costs 1: C runs
    assert runs[("sac", 0)] == runs[("sac", 1)] == 100  # dearer than C: its own budget, the cost stops it
    assert runs[("greedy_ac", 0)] == 130  # cheaper: the runs C buys at its mean cost a run
    cells[-1] = cell("greedy_ac", 1, 40.0)  # each seed its own
    runs = {(c.sampler, c.seed): c.budget for c in equal_cost_cells(cells, "akmcs_cover")}
    assert (runs[("greedy_ac", 0)], runs[("greedy_ac", 1)]) == (130, 163)
    assert ("akmcs_cover", 0) not in runs


def _cell(sampler, seed, final, curve, cost):
    """A finished cell as `training.bench.run_cell` writes it, with only what `summarize` reads."""
    return {"problem": "bar2", "sampler": sampler, "seed": seed, "noise": 0.05, "budget": 100, "runs": 100,
            "misclassification": final, "cost_monte_carlo": cost, "cost_iterative": 100.0, "support_vectors": 50,
            "table1": None, "table1_daemon": None,
            "curve": [[runs, c, runs, m, None] for runs, c, m in curve]}  # runs, monte_carlo, iterative, label SVM, regression


def test_cost_to_reach_greedy_is_a_mean_only_when_every_seed_reaches_it_and_says_how_many_do():
    from training.bench import summarize, summary_markdown

    greedy = [_cell("greedy", k, m, [(50, 50.0, 0.03), (100, 100.0, m)], 100.0) for k, m in enumerate((0.01, 0.02))]
    # greedy's mean final is 1.5 %: the fast sampler gets there at cost 20 and 30, the slow one on one seed only
    fast = [_cell("fast", 0, 0.01, [(20, 20.0, 0.012), (40, 45.0, 0.01)], 45.0),
            _cell("fast", 1, 0.01, [(20, 20.0, 0.02), (40, 30.0, 0.015)], 30.0)]
    slow = [_cell("slow", 0, 0.01, [(50, 60.0, 0.01)], 60.0), _cell("slow", 1, 0.03, [(50, 60.0, 0.03)], 60.0)]
    rows = {r["sampler"]: r for r in summarize(greedy + fast + slow)}
    assert rows["fast"]["cost_to_greedy_final"] == pytest.approx(25.0)
    assert rows["fast"]["cost_to_greedy_final_seeds"] == 2
    assert rows["fast"]["cost_to_greedy_final_ratio"] == pytest.approx(0.25)
    assert rows["slow"]["cost_to_greedy_final"] is None and rows["slow"]["cost_to_greedy_final_seeds"] == 1
    assert rows["greedy"]["cost_to_greedy_final_seeds"] == 1  # its own mean: one seed above it
    # the mean curve: fast's seeds are at 1.2 and 1.0 % from cost 30 on; greedy's mean is 1.5 % at 100;
    # slow's stays at 2 %
    assert rows["fast"]["mean_curve_cost_to_greedy_final"] == pytest.approx(30.0)
    assert rows["greedy"]["mean_curve_cost_to_greedy_final"] == pytest.approx(100.0)
    assert rows["slow"]["mean_curve_cost_to_greedy_final"] is None
    md = summary_markdown(list(rows.values()), "fast")
    line = {s: next(x for x in md.splitlines() if x.startswith(f"| bar2 | 0.05 | {s} | ")) for s in rows}
    assert line["fast"].endswith("| 25.0 (0.25x greedy's) | 30.0 (0.30x greedy's) |")
    assert line["slow"].endswith("| – (1 of 2 seeds reach it) | – |")
