"""``mavguard-train bench``: every sampler on every problem over seeds, as one table of cells.

A cell is one ``fit`` (problem, sampler, seed, run budget, sigma0) and what it measured: the shipped
model's misclassification on the problem's fixed 10,000-input test set against the noise-free
truth, its runs and cost under both cost models, Table 1 (`training.evaluate.table1`: Algorithm 2 as
the paper has it, and the daemon's own selector as ``mavguard run`` loads it by default), and the curves of the paper's figures: the loop's classifier's misclassification at
every refit against runs and against the total cost under both cost models (Figs. 8-13 and the cost
axis they lack), each run's tolerance against its index (Fig. 7) and the critic's error before each
run (Fig. 14). The sampler ``gp_reference`` is anchors.md's outside reference
(`training.anchors.gp_random_reference`), measured at the same budgets. Then, unless
``--no-equal-cost``, every other sampler and the reference again, stopped at the default sampler's
mean final cost (`training.equal_cost`): the paper's claim is accuracy at lower cost. Cells are independent, so
they fan out over the fit's executors (``--executor local:N`` or ``dask://HOST:PORT``; ``--jobs N``
is ``local:N``); each is seeded, so the table does not depend on where or how many run at once.

Written to ``--out DIR``: ``cells.jsonl`` (each cell as it finishes; a cell already there is not
recomputed, so an interrupted bench resumes), ``cells.csv``, ``cells.json`` (DESIGN.md's
``bench --json`` document), ``summary.md`` and the PNGs of `training.bench_plots`; the models of
the 2-D problems are kept in ``models/`` for the region plots.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

TABLE1_KEYS = {"paper": "table1", "daemon": "table1_daemon"}
"""Each Table 1 selector (`training.evaluate.TABLE1_SELECTORS`) and the key its rows go under in
cells, CSV and JSON."""

#: Budgets of the issue's comparison (runs); other problems default to 100 runs per dimension.
DEFAULT_BUDGETS = {"bar2": 100, "quadrotor": 300, "nonconvex": 150, "multimodal": 150, "bar10": 300, "disjoint4": 300}


@dataclass(frozen=True)
class Cell:
    problem: str
    sampler: str
    seed: int
    budget: int
    noise: float = 0.05
    small: bool = False
    """A quick cell (`SMALL`: smaller pool, regression and Table 1) for checking the bench itself."""
    cost_budget: float | None = None
    """An equal-cost cell (`equal_cost_cells`): the fit stops once its total monte_carlo cost reaches
    this, and ``budget`` only caps its runs."""


def small_config() -> dict:
    """`TrainConfig` fields of a quick cell (``--small``): a smaller pool, regression and critic,
    and two of the classifier's sources (still ranked held out, one a Gaussian process, fitted
    without restarts), to check the bench and the trainer's plumbing, not to measure."""
    from .classifier import RegressionSVMConfig

    return dict(pool_size=2000, check_size=200, critic_steps=200, critic_iters=200,
                regression_svm=RegressionSVMConfig(pool=10_000, near=600, uniform=300, gammas=(8.0,), validation=1000,
                                                   sources=("critic", "gp"), gp_restarts=0))


def budget_for(problem: str, dim: int, budget: int | None) -> int:
    return budget if budget is not None else DEFAULT_BUDGETS.get(problem, 100 * dim)


REFERENCE = "gp_reference"
"""The pseudo-sampler name of anchors.md's GP-regression-on-random-design reference."""


def cell_key(c) -> tuple:
    """What identifies a cell (a `Cell` or a finished cell's dict) in the journal."""
    get = (lambda k: c.get(k, False)) if isinstance(c, dict) else (lambda k: getattr(c, k))
    cost = c.get("cost_budget") if isinstance(c, dict) else c.cost_budget  # a journal line from before has none
    return (get("problem"), get("sampler"), int(get("seed")), int(get("budget")), float(get("noise")), bool(get("small")),
            None if cost is None else round(float(cost), 6))


def run_cell(cell: Cell, models_dir: str | None = None) -> dict:
    """Fit and evaluate one cell (top level: it runs in worker processes)."""
    import time

    from mavguard.model import save_model

    from .evaluate import misclassification, table1
    from .problem import cost_of
    from .problems import get_problem
    from .samplers import make_sampler
    from .trainer import TrainConfig, fit

    problem = get_problem(cell.problem, eps_ref=cell.noise)
    base = {"problem": cell.problem, "sampler": cell.sampler, "seed": cell.seed, "budget": cell.budget, "noise": cell.noise,
            "small": cell.small, "cost_budget": cell.cost_budget}
    t0 = time.perf_counter()
    if cell.sampler == REFERENCE:
        from .anchors import gp_random_reference

        ref = gp_random_reference(problem, cell.budget, cell.seed, cell.noise)
        return {**base, "runs": ref["runs"], "cost": ref["cost"], "cost_monte_carlo": ref["cost"], "cost_iterative": ref["cost"],
                "misclassification": ref["misclassification"], "classifier": "gp", "support_vectors": None,
                "table1": None, "table1_daemon": None, "curve": [], "eps": [], "critic_err": [], "seconds": time.perf_counter() - t0}
    x_test = problem.box.to_unit(problem.test_set)
    curve = []

    sampler = make_sampler(cell.sampler)

    def progress(runs, cost, changed, classifier):
        mis = float(np.mean((classifier.decision_function(x_test) >= 0) != problem.test_labels))
        reg = getattr(sampler, "regression_of_f_hat", lambda: None)()
        mis_reg = None if reg is None else float(np.mean((np.nan_to_num(reg(x_test), nan=-1.0) >= 0) != problem.test_labels))
        curve.append([int(runs), mis, mis_reg])

    extra = small_config() if cell.small else {}
    config = TrainConfig(budget_runs=cell.budget, budget_cost=cell.cost_budget, eps_ref=cell.noise, **extra)
    res = fit(problem, sampler, config, seed=cell.seed, progress=progress)
    eps = np.asarray(res.history.eps, float)
    mc = np.cumsum(cost_of(eps, cell.noise, "monte_carlo"))
    it = np.cumsum(cost_of(eps, cell.noise, "iterative"))
    curve = [[r, float(mc[r - 1]), float(it[r - 1]), m, m_reg] for r, m, m_reg in curve]
    _, f_hat, _, _ = res.history.arrays()
    r_obs = -np.minimum(np.abs(np.nan_to_num(f_hat, nan=5.0)), 5.0)
    critic_err = np.abs(np.asarray(res.history.rbar_before, float) - r_obs)
    n1 = {"n": 200} if cell.small else {}
    final = cell.cost_budget is None  # an equal-cost cell is there for its misclassification alone
    t1, t1d = (table1(res.model, problem, **n1), table1(res.model, problem, selector="daemon", **n1)) if final else (None, None)
    if models_dir is not None and problem.dim == 2 and final:
        save_model(res.model, Path(models_dir) / f"{cell.problem}-{cell.sampler}-{cell.seed}-{cell.budget}.mgm")
    x = problem.box.from_unit(np.asarray(res.history.x_unit))
    return {**base, "runs": res.runs, "cost": res.cost, "cost_monte_carlo": res.model.meta["cost_monte_carlo"],
            "cost_iterative": res.model.meta["cost_iterative"],
            "misclassification": misclassification(res.model, problem),
            "classifier": res.model.meta.get("classifier", {}).get("kind"),
            "support_vectors": int(len(res.model.svm.support_vectors)),
            "median_abs_margin_last50": float(np.median(np.abs(problem.true_margin(x[-50:])))),
            "table1": t1 and _finite(t1), "table1_daemon": t1d and _finite(t1d),
            "curve": curve, "eps": eps.tolist(), "x": x.tolist() if problem.dim == 2 else None,
            "critic_err": [None if not np.isfinite(e) else float(e) for e in critic_err],
            "seconds": time.perf_counter() - t0}


def _finite(d: dict) -> dict:
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()}


def mean_sd(v) -> tuple[float | None, float | None]:
    v = np.asarray([x for x in v if x is not None], float)
    if v.size == 0:
        return None, None
    return float(v.mean()), (float(v.std(ddof=1)) if v.size > 1 else 0.0)


def curve_points(cell: dict, model: str = "monte_carlo") -> list[tuple[float, float]]:
    """A cell's learning curve as (total cost under ``model``, misclassification) at each refit, in
    the run order, then its shipped model at its final cost. A refit's misclassification is the
    better of the loop's label SVM and the sampler's regression."""
    col = 1 if model == "monte_carlo" else 2
    return ([(row[col], min(m for m in row[3:] if m is not None)) for row in cell["curve"]]
            + [(cell["cost_" + model], cell["misclassification"])])


def cost_to_reach(cell: dict, target: float, model: str = "monte_carlo") -> float | None:
    """Total cost (``model``) at the first refit whose classifier is at or below ``target``
    misclassification (`curve_points`), else the final cost if the shipped model is, else ``None``."""
    return next((cost for cost, mis in curve_points(cell, model) if mis <= target), None)


def mean_curve_cost_to_reach(cells: list[dict], target: float, model: str = "monte_carlo") -> float | None:
    """The total cost (``model``) at which the mean over ``cells`` (the seeds) of the misclassification
    first reaches ``target``, else ``None``: the mean curve of Figs. 8-13 drawn against cost. At cost
    ``c`` a seed counts with its classifier at the last refit it had paid for by ``c`` (`curve_points`),
    its shipped model's from its final cost on, and as 100 % before its first refit. Unlike the mean
    of `cost_to_reach`, one seed that never gets there does not leave it undefined, only later."""
    steps = []  # per seed: the costs at which its classifier changes, and the misclassification from there
    for cell in cells:
        pts = sorted(curve_points(cell, model), key=lambda p: p[0])
        steps.append((np.array([p[0] for p in pts]), np.array([p[1] for p in pts])))
    for c in np.unique(np.concatenate([cost for cost, _ in steps])):
        at = [mis[np.searchsorted(cost, c, side="right") - 1] if cost[0] <= c else 1.0 for cost, mis in steps]
        if float(np.mean(at)) <= target:
            return float(c)
    return None


def summarize(cells: list[dict]) -> list[dict]:
    """Mean and standard deviation over the seeds of each (problem, sampler, sigma0)."""
    rows = []
    keys = sorted({(c["problem"], c["sampler"], c["noise"]) for c in cells})
    of_greedy = {(k[0], k[2]): [c for c in cells if (c["problem"], c["sampler"], c["noise"]) == (k[0], "greedy", k[2])]
                 for k in keys}
    greedy = {k: mean_sd([c["misclassification"] for c in cs])[0] for k, cs in of_greedy.items()}
    greedy_cost = {k: mean_sd([c["cost_monte_carlo"] for c in cs])[0] for k, cs in of_greedy.items()}
    for prob, smp, noise in keys:
        cs = [c for c in cells if (c["problem"], c["sampler"], c["noise"]) == (prob, smp, noise)]
        mis_m, mis_sd = mean_sd([c["misclassification"] for c in cs])
        row = {"problem": prob, "sampler": smp, "noise": noise, "seeds": len(cs), "budget": cs[0]["budget"],
               "runs": float(np.mean([c["runs"] for c in cs])),
               "misclassification_mean": mis_m, "misclassification_sd": mis_sd,
               "cost_monte_carlo_mean": mean_sd([c["cost_monte_carlo"] for c in cs])[0],
               "cost_iterative_mean": mean_sd([c["cost_iterative"] for c in cs])[0],
               "support_vectors_mean": mean_sd([c.get("support_vectors") for c in cs])[0]}
        for key in TABLE1_KEYS.values():  # a cell from before the daemon's row has none of it
            t1 = [c[key] for c in cs if c.get(key)]
            row[f"{key}_candidates"] = mean_sd([t["candidates"] for t in t1])[0]
            row[f"{key}_targets"] = mean_sd([t["targets"] for t in t1])[0]
            row[f"{key}_no_target"] = mean_sd([t["no_target"] / t["n"] for t in t1])[0]
            row[f"{key}_valid_unchanged"] = mean_sd([t.get("valid_unchanged") for t in t1])[0]
        t1 = [c["table1_daemon"] for c in cs if c.get("table1_daemon")]
        row["table1_daemon_error_bound"] = mean_sd([t.get("error_bound") for t in t1])[0]
        row["table1_daemon_boundary_overestimate"] = mean_sd([(t.get("boundary_overestimate") or {}).get("max") for t in t1])[0]
        uni = [t["certified_uniform"] for t in t1 if t.get("certified_uniform")]  # cells from before it have none
        row["table1_daemon_certified_invalid"] = (f"{sum(u['certified_invalid'] for u in uni)}/{sum(u['n'] for u in uni)}"
                                                  if uni else None)
        g = greedy.get((prob, noise))
        ranked = g is not None and smp != REFERENCE
        reach = [cost_to_reach(c, g) for c in cs] if ranked else []
        # the mean over the seeds only when every seed gets there (a mean of those that do would flatter);
        # how many do, and the mean against greedy's own final cost (the "<= 0.5x"), go with it
        row["cost_to_greedy_final_seeds"] = sum(r is not None for r in reach) if reach else None
        row["cost_to_greedy_final"] = (mean_sd(reach)[0] if reach and all(r is not None for r in reach) else None)
        row["mean_curve_cost_to_greedy_final"] = mean_curve_cost_to_reach(cs, g) if ranked else None
        gc = greedy_cost.get((prob, noise))
        for key in ("cost_to_greedy_final", "mean_curve_cost_to_greedy_final"):
            row[f"{key}_ratio"] = row[key] / gc if row[key] is not None and gc else None
        rows.append(row)
    return rows


def _pct(x) -> str:
    return "–" if x is None else f"{100 * x:.2f}"


def _num(x) -> str:
    return "–" if x is None else f"{x:.3f}"


def _reach(row: dict, key: str) -> str:
    """A cost-to-greedy cell: the cost and its ratio to greedy's final cost; for the mean over the
    seeds, how many get there when not all do (– without greedy's row)."""
    if row.get(key) is not None:
        ratio = row.get(f"{key}_ratio")
        return f"{row[key]:.1f}" + ("" if ratio is None else f" ({ratio:.2f}x greedy's)")
    seeds = row.get(f"{key}_seeds")
    return "–" if seeds is None else f"– ({seeds} of {row['seeds']} seeds reach it)"


def summary_markdown(summary: list[dict], default_sampler: str) -> str:
    """The tables of summary.md: the final budget, the cost to reach greedy, Table 1."""
    out = [f"# mavguard-train bench\n\nDefault sampler: `{default_sampler}`. Misclassification: share of the problem's "
           "fixed 10,000 uniform test inputs the shipped model labels differently from the noise-free truth "
           "(`gp_reference`: anchors.md's GP regression of each QoI on a random design, classified by the limits; "
           "not a loadable model). Cost: in runs at sigma0 (monte_carlo: (sigma0/eps)^2 a run; iterative: "
           "1 + log2(sigma0/eps)). Mean ± sd over the seeds. Cost to reach greedy's final: the monte_carlo cost at "
           "the first refit whose classifier is at or below greedy's mean final misclassification (else the final "
           "cost if the shipped model is), the mean over the seeds when every seed reaches it; of the mean curve: "
           "the cost at which the mean over the seeds of the misclassification (each seed's classifier at its last "
           "refit by then) first reaches it.\n",
           "## Misclassification at the final budget\n",
           "| problem | sigma0 | sampler | seeds | runs | misclassification % | cost (monte_carlo) | cost (iterative) | SVs | "
           "cost (monte_carlo) to reach greedy's final | the same, of the mean curve |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary:
        sd = "" if r["misclassification_sd"] is None else f" ± {100 * r['misclassification_sd']:.2f}"
        svs = "–" if r["support_vectors_mean"] is None else f"{r['support_vectors_mean']:.0f}"
        reach = f"{_reach(r, 'cost_to_greedy_final')} | {_reach(r, 'mean_curve_cost_to_greedy_final')}"
        out.append(f"| {r['problem']} | {r['noise']:g} | {r['sampler']} | {r['seeds']} | {r['runs']:.0f} | "
                   f"{_pct(r['misclassification_mean'])}{sd} | {r['cost_monte_carlo_mean']:.1f} | {r['cost_iterative_mean']:.1f} | "
                   f"{svs} | {reach} |")
    out += ["\n## Table 1 (1,000 random candidates: misclassification on them and on the selector's targets)\n",
            "Selector `paper`: Algorithm 2 as the paper has it (D = 64 perturbations of 0.1 of each input's "
            "half-width, the safest the SVM calls valid). Selector `daemon`: what `mavguard run` does with each "
            "candidate with its default settings: forward it if certified, else the minimax selector's replacement "
            "(quadrotor: exactly the daemon's; the other problems have no fallback input, so no path certificate, and "
            "the line candidates lead to the valid input the critic puts farthest from the boundary, each certified "
            "at its own point). Without a target: the selector found nothing (the daemon sends its fallback). "
            "Valid forwarded: the share of the truly valid candidates the daemon forwards unchanged. Bound: the critic "
            "error bound a request must clear (from the model file, as the daemon takes it; not asked where the sign "
            "gate is sure by its sure_k sd); overestimate: the largest "
            "|rbar| - |f| of the critic where the truth is within 0.05 of the boundary (what Theorem 2's bound must "
            "cover), mean over the seeds. Invalid certified: truly invalid inputs the daemon's certificate alone passes, "
            "of 20 uniform inputs per candidate, summed over the seeds.\n",
            "| problem | sigma0 | sampler | selector | candidates % | targets % | without a target % | valid forwarded % | "
            "bound | overestimate | invalid certified |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary:
        for name, key in TABLE1_KEYS.items():
            if r[f"{key}_candidates"] is not None:
                out.append(f"| {r['problem']} | {r['noise']:g} | {r['sampler']} | {name} | {_pct(r[f'{key}_candidates'])} | "
                           f"{_pct(r[f'{key}_targets'])} | {_pct(r[f'{key}_no_target'])} | {_pct(r[f'{key}_valid_unchanged'])} | "
                           f"{_num(r.get(f'{key}_error_bound'))} | {_num(r.get(f'{key}_boundary_overestimate'))} | "
                           f"{r.get(f'{key}_certified_invalid') or '–'} |")
    return "\n".join(out) + "\n"


SCALARS = ("problem", "sampler", "seed", "budget", "cost_budget", "noise", "runs", "cost", "cost_monte_carlo",
           "cost_iterative", "misclassification", "classifier", "support_vectors", "seconds")


def write_outputs(out: Path, cells: list[dict], default_sampler: str, sections: dict | None = None,
                  appendix: str = "") -> dict:
    """cells.csv (every cell), and from the final-budget cells curves.csv, cells.json, summary.md and
    the PNGs; the equal-cost cells (`training.equal_cost`) go to cells.json's ``equal_cost_cells``.
    ``sections`` are more keys of cells.json (the equal-cost rows, Fig. 15's), ``appendix`` their
    text at the end of summary.md."""
    from . import bench_plots

    out.mkdir(parents=True, exist_ok=True)
    final = [c for c in cells if c.get("cost_budget") is None]
    with open(out / "cells.csv", "w", newline="") as f:
        t1_cols = [f"{key}_{v}" for key in TABLE1_KEYS.values() for v in ("candidates", "targets", "no_target")]
        w = csv.DictWriter(f, fieldnames=list(SCALARS) + t1_cols)
        w.writeheader()
        for c in cells:
            t1 = {f"{key}_{v}": (c.get(key) or {}).get(v) for key in TABLE1_KEYS.values()
                  for v in ("candidates", "targets", "no_target")}
            w.writerow({**{k: c.get(k) for k in SCALARS}, **t1})
    with open(out / "curves.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["problem", "sampler", "seed", "noise", "runs", "cost_monte_carlo", "cost_iterative",
                    "misclassification_loop_svm", "misclassification_regression"])
        for c in final:
            for row in c["curve"]:
                w.writerow([c["problem"], c["sampler"], c["seed"], c["noise"], *row[:4], row[4] if len(row) > 4 else ""])
    summary = summarize(final)
    table1, table1_daemon = ([{"problem": c["problem"], "sampler": c["sampler"], "seed": c["seed"], "noise": c["noise"], **c[key]}
                              for c in final if c.get(key)] for key in TABLE1_KEYS.values())
    doc = {"default_sampler": default_sampler, "cells": final, "summary": summary, "table1": table1,
           "table1_daemon": table1_daemon, "fault_detection": [],
           "equal_cost_cells": [c for c in cells if c.get("cost_budget") is not None], **(sections or {})}
    (out / "cells.json").write_text(json.dumps(doc, indent=2, allow_nan=False))
    (out / "summary.md").write_text(summary_markdown(summary, default_sampler) + bench_plots.write_all(out, final) + appendix)
    return doc


def run_bench(cells: list[Cell], executor: str | None = None, progress: bool = False, journal: Path | None = None,
              models_dir: Path | None = None) -> list[dict]:
    """Run the cells on ``executor`` (a `training.executors` spec: ``local:N``, ``dask://HOST:PORT``;
    ``None`` or ``local:1``: in this process), as many at once as it has workers.

    Each finished cell is appended to ``journal`` (JSON lines) at once; cells already in it are
    read back, not recomputed, so an interrupted bench resumes where it stopped.
    """
    import concurrent.futures as cf

    from tqdm import tqdm

    from .executors import open_executor

    wanted = {cell_key(c) for c in cells}
    have = {}
    if journal is not None and journal.exists():
        for line in journal.read_text().splitlines():
            try:
                r = json.loads(line)
            except ValueError:  # a line cut off by an interrupt
                continue
            if cell_key(r) in wanted:
                have[cell_key(r)] = r
    todo = [c for c in cells if cell_key(c) not in have]
    bar = tqdm(total=len(cells), initial=len(cells) - len(todo), unit="fit", disable=not progress)
    results: list[dict] = list(have.values())
    sink = open(journal, "a") if journal is not None else None
    mdir = None if models_dir is None else str(models_dir)

    def done(r: dict) -> None:
        results.append(r)
        bar.update(1)
        if sink is not None:
            sink.write(json.dumps(r, allow_nan=False) + "\n")
            sink.flush()

    try:
        with open_executor(executor) as pool:
            if pool.inline:
                for c in todo:
                    done(run_cell(c, mdir))
            else:
                futs = [pool.executor.submit(run_cell, c, mdir) for c in todo]
                for f in cf.as_completed(futs):
                    done(f.result())
    finally:
        bar.close()
        if sink is not None:
            sink.close()
    order = {cell_key(c): i for i, c in enumerate(cells)}
    return sorted(results, key=lambda r: order[cell_key(r)])
