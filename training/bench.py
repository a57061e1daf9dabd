"""``mavguard-train bench``: every sampler on every problem over seeds, as one table of cells.

A cell is one ``fit`` (problem, sampler, seed, run budget) and its misclassification on the
problem's fixed 10,000-input test set against the noise-free truth, with its runs and cost under
both cost models. Cells are independent, so they fan out over the fit's executors (``--executor
local:N`` or ``dask://HOST:PORT``; ``--jobs N`` is ``local:N``); each is seeded, so the table does
not depend on where or how many run at once.

Written to ``--out DIR``: ``cells.jsonl`` (each cell as it finishes), ``cells.csv``, ``cells.json`` (DESIGN.md's ``bench --json`` document)
and ``summary.md`` (mean and spread over the seeds per problem and sampler). The paper's curves
against the number of runs and the cost, Table 1 and fault detection belong to the benchmarks
that build on this; their keys are present and empty here.
"""

from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Budgets of the issue's comparison (runs); other problems default to 100 runs per dimension.
DEFAULT_BUDGETS = {"bar2": 100, "quadrotor": 300}


@dataclass(frozen=True)
class Cell:
    problem: str
    sampler: str
    seed: int
    budget: int
    noise: float = 0.05


def budget_for(problem: str, dim: int, budget: int | None) -> int:
    return budget if budget is not None else DEFAULT_BUDGETS.get(problem, 100 * dim)


def run_cell(cell: Cell) -> dict:
    """Fit and evaluate one cell (top level: it runs in worker processes)."""
    import time

    from .evaluate import misclassification
    from .problems import get_problem
    from .samplers import make_sampler
    from .trainer import TrainConfig, fit

    problem = get_problem(cell.problem, eps_ref=cell.noise)
    t0 = time.perf_counter()
    res = fit(problem, make_sampler(cell.sampler), TrainConfig(budget_runs=cell.budget, eps_ref=cell.noise), seed=cell.seed)
    x = problem.box.from_unit(np.asarray(res.history.x_unit))
    last = np.abs(problem.true_margin(x[-50:]))
    return {"problem": cell.problem, "sampler": cell.sampler, "seed": cell.seed, "budget": cell.budget,
            "runs": res.runs, "cost": res.cost, "cost_monte_carlo": res.model.meta["cost_monte_carlo"],
            "cost_iterative": res.model.meta["cost_iterative"],
            "misclassification": misclassification(res.model, problem),
            "median_abs_margin_last50": float(np.median(last)), "seconds": time.perf_counter() - t0}


def summarize(cells: list[dict]) -> list[dict]:
    """Mean and standard deviation over the seeds of each (problem, sampler)."""
    rows = []
    keys = sorted({(c["problem"], c["sampler"]) for c in cells})
    for prob, smp in keys:
        cs = [c for c in cells if c["problem"] == prob and c["sampler"] == smp]
        mis = np.array([c["misclassification"] for c in cs])
        rows.append({"problem": prob, "sampler": smp, "seeds": len(cs), "runs": float(np.mean([c["runs"] for c in cs])),
                     "misclassification_mean": float(mis.mean()), "misclassification_sd": float(mis.std(ddof=1)) if len(cs) > 1 else 0.0,
                     "cost_mean": float(np.mean([c["cost"] for c in cs])),
                     "median_abs_margin_last50": float(np.median([c["median_abs_margin_last50"] for c in cs]))})
    return rows


def write_outputs(out: Path, cells: list[dict], default_sampler: str) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "cells.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(cells[0]))
        w.writeheader()
        w.writerows(cells)
    summary = summarize(cells)
    doc = {"default_sampler": default_sampler, "cells": cells, "summary": summary, "table1": [], "fault_detection": []}
    (out / "cells.json").write_text(json.dumps(doc, indent=2))
    lines = ["| problem | sampler | seeds | runs | misclassification % (mean ± sd) | cost | median abs(f_hat), last 50 |",
             "|---|---|---|---|---|---|---|"]
    for r in summary:
        lines.append(f"| {r['problem']} | {r['sampler']} | {r['seeds']} | {r['runs']:.0f} | "
                     f"{100 * r['misclassification_mean']:.2f} ± {100 * r['misclassification_sd']:.2f} | "
                     f"{r['cost_mean']:.1f} | {r['median_abs_margin_last50']:.3f} |")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    return doc


def run_bench(cells: list[Cell], executor: str | None = None, progress: bool = False, journal: Path | None = None) -> list[dict]:
    """Run the cells on ``executor`` (a `training.executors` spec: ``local:N``, ``dask://HOST:PORT``;
    ``None`` or ``local:1``: in this process), as many at once as it has workers.

    Each finished cell is appended to ``journal`` (JSON lines) at once, so an interrupted sweep
    keeps what it measured.
    """
    import concurrent.futures as cf

    from tqdm import tqdm

    from .executors import open_executor

    bar = tqdm(total=len(cells), unit="fit", disable=not progress)
    results: list[dict] = []
    sink = open(journal, "a") if journal is not None else None

    def done(r: dict) -> None:
        results.append(r)
        bar.update(1)
        if sink is not None:
            sink.write(json.dumps(r) + "\n")
            sink.flush()

    try:
        with open_executor(executor) as pool:
            if pool.inline:
                for c in cells:
                    done(run_cell(c))
            else:
                futs = [pool.executor.submit(run_cell, c) for c in cells]
                for f in cf.as_completed(futs):
                    done(f.result())
    finally:
        bar.close()
        if sink is not None:
            sink.close()
    order = {c: i for i, c in enumerate((c.problem, c.sampler, c.seed) for c in cells)}
    return sorted(results, key=lambda r: order[(r["problem"], r["sampler"], r["seed"])])


def default_jobs() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))
