"""The ``fit``, ``evaluate``, ``bench`` and ``refine`` subcommands of ``mavguard-train`` (DESIGN.md, "Command line")."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from mavguard.config import DaemonConfig
from mavguard.errors import ConfigError
from mavguard.model import load_model, save_model
from mavguard.setpoint_filter import certifiable_note, filter_bounds
from mavguard.sign_gate import SIGN_GATE_K, SIGN_GATE_SURE_K

from .algorithm1 import SHIPPED_CRITICS
from .classifier import CLASSIFIERS, DEFAULT_CLASSIFIER
from .evaluate import misclassification, table1
from .executors import open_executor, usable_cores
from .journal import Journal, journal_path
from .problem import COST_MODELS
from .problems import get_problem
from .samplers import DEFAULT_SAMPLER, SAMPLERS, make_sampler
from .trainer import TrainConfig, fit


def _json_out(doc) -> None:
    json.dump(doc, sys.stdout, indent=2, allow_nan=False, default=_jsonable)
    sys.stdout.write("\n")


def _jsonable(x):
    try:
        return float(x)
    except (TypeError, ValueError):
        return str(x)


def _finite(x):
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x


def _progress_bar(total: int, enabled: bool, problem):
    """tqdm on stderr: runs, total cost, and the current misclassification on the test set (or,
    for a problem without a truth, the share of the check set that changed class at the refit)."""
    if not enabled:
        return None, lambda: None
    from tqdm import tqdm

    bar = tqdm(total=total, unit="run", file=sys.stderr, dynamic_ncols=True)
    state = {"runs": 0}
    x_test = problem.box.to_unit(problem.test_set) if problem.truth is not None else None

    def update(runs, cost, changed, classifier):
        bar.update(runs - state["runs"])
        state["runs"] = runs
        if x_test is not None:
            mis = float(np.mean((classifier.decision_function(x_test) >= 0) != problem.test_labels))
            bar.set_postfix(cost=f"{cost:.1f}", misclass=f"{100 * mis:.2f}%")
        else:
            bar.set_postfix(cost=f"{cost:.1f}", changed=f"{changed:.3f}")

    return update, bar.close


def _fitting_bar(enabled: bool, runs_done):
    """tqdm on stderr for the fits after the runs (`training.trainer.fit`'s ``fitting``), opened as
    they start, once ``runs_done()`` has closed the runs' bar; and what closes it."""
    if not enabled:
        return None, lambda: None
    from tqdm import tqdm

    bar = []

    def update(done, total):
        if not bar:
            runs_done()
            bar.append(tqdm(total=total, desc="critic, Gaussian processes, K-fold, SVM", unit="fit", file=sys.stderr,
                            dynamic_ncols=True))
        bar[0].update(done - bar[0].n)

    return update, lambda: bar and bar[0].close()


def cmd_fit(args) -> int:
    if args.budget < 1:
        raise ConfigError("--budget", f"{args.budget} runs is no budget", "a positive number of runs, e.g. 100")
    if not 0.0 <= args.converge < 1.0:
        raise ConfigError("--converge", f"{args.converge} is not a share", "a number in [0, 1), e.g. 0.002")
    if args.budget_cost is not None and not args.budget_cost > 0:
        raise ConfigError("--budget-cost", f"{args.budget_cost} is no budget", "a positive cost")
    problem = get_problem(args.problem, cost_model=args.cost_model, eps_ref=args.noise)
    sampler = make_sampler(args.sampler)
    out = Path(args.out)
    if out.is_dir():
        raise ConfigError("--out", f"{out} is a directory", "a file path, e.g. models/quadrotor.mgm")
    if args.batch is not None and args.batch < 1:
        raise ConfigError("--batch", f"{args.batch} runs in flight", "a positive number, e.g. the executor's width")
    if not args.sign_gate_k >= 0:  # NaN too
        raise ConfigError("--sign-gate-k", f"{args.sign_gate_k}", f"0 or more posterior standard deviations, e.g. {SIGN_GATE_K:g}")
    if not (args.sign_gate_sure_k == 0 or args.sign_gate_sure_k >= args.sign_gate_k):
        raise ConfigError("--sign-gate-sure-k", f"{args.sign_gate_sure_k}",
                          f"at least --sign-gate-k ({args.sign_gate_k:g}), or 0 to ask the critic's error bound everywhere")
    if args.retries < 0:
        raise ConfigError("--retries", f"{args.retries}", "0 or more")
    if args.threads is not None and args.threads < 1:
        raise ConfigError("--threads", f"{args.threads}", "1 or more, e.g. the number of cores")
    if args.run_timeout is not None and not args.run_timeout > 0:
        raise ConfigError("--run-timeout", f"{args.run_timeout} s", "a positive number of seconds")
    with open_executor(args.executor) as pool:
        config = TrainConfig(budget_runs=args.budget, budget_cost=args.budget_cost, eps_ref=args.noise, converge_tol=args.converge,
                             batch=args.batch if args.batch is not None else pool.width, shipped_critic=args.critic,
                             retries=args.retries, run_timeout_s=args.run_timeout, classifier=args.classifier,
                             sign_gate=not args.no_sign_gate, sign_gate_k=args.sign_gate_k,
                             sign_gate_sure_k=args.sign_gate_sure_k or None)
        journal = Journal(journal_path(out), _journal_header(args, problem, sampler, config), fresh=args.fresh)
        show = (not args.json) and sys.stderr.isatty()
        progress, close = _progress_bar(args.budget, show, problem)
        fitting, close_fitting = _fitting_bar(show, close)
        try:
            result = fit(problem, sampler, config, seed=args.seed, executor=pool, progress=progress, journal=journal,
                         threads=args.threads or usable_cores(), fitting=fitting)
        finally:
            close()
            close_fitting()
    model = result.model
    model.meta["cost_model"] = args.cost_model
    mis = misclassification(model, problem) if problem.truth is not None else None
    model.meta["misclassification"] = mis
    save_model(model, out)
    doc = {"model": str(out), "problem": problem.name, "sampler": sampler.name, "seed": args.seed,
           "runs": result.runs, "cost": result.cost, "cost_model": args.cost_model,
           "misclassification": mis, "support_vectors": int(len(model.svm.support_vectors)),
           "batch": config.batch, "executor": pool.spec, "journal": str(journal.path),
           "replayed_runs": model.meta["replayed_runs"], "failed_runs": model.meta["failed_runs"],
           "cancelled_runs": len(model.meta["cancelled_runs"]), "sign_gate": model.meta.get("sign_gate")}
    bound = filter_bounds(model, DaemonConfig().filter)[0]
    doc["certifiable_share"], note = certifiable_note(model, bound)
    if args.json:
        _json_out(doc)
    else:
        mis_txt = "n/a (no truth)" if mis is None else f"{100 * mis:.2f} %"
        print(f"{problem.name}: {sampler.name} seed {args.seed}: {result.runs} runs, cost {result.cost:.1f} "
              f"({args.cost_model}); misclassification {mis_txt}\nmodel written to {out}")
        if doc["certifiable_share"] is not None:
            gate = (f", and where its sign gate is sure by {model.gate.k:g} sd on {len(model.gate.inputs)} runs"
                    if model.gate is not None else "")
            if model.gate is not None and model.gate.sure_k is not None:
                gate += f"; or sure by {model.gate.sure_k:g} sd, without the bound"
            cert = model.error_stats.get("certification") or {}
            raised = (f", raised to cover the {cert['misclassified_runs']} runs its classifier gets wrong held out"
                      if cert.get("raised") else "")
            print(f"the daemon's filter, at its default settings, can pass {doc['certifiable_share']:.1%} of the trained "
                  f"box unchanged (critic error bound {bound:.3f}{raised}{gate})")
        if doc["failed_runs"]:
            print(f"{len(doc['failed_runs'])} runs failed every attempt (listed in the model's metadata):", file=sys.stderr)
            for r in doc["failed_runs"]:
                print(f"  run {r['index']} a={r['a']}: {r['error']}", file=sys.stderr)
        if doc["replayed_runs"]:
            print(f"{doc['replayed_runs']} runs taken from the journal {journal.path}, not run again")
    if note:
        print(f"warning: {note}", file=sys.stderr)
    return 0


def _journal_header(args, problem, sampler, config) -> dict:
    """What a journal is for: a resumed fit must be the same fit (the budgets may grow)."""
    from dataclasses import asdict

    settings = {k: v for k, v in asdict(config).items() if k not in ("budget_runs", "budget_cost")}
    return {"problem": problem.name, "problem_arg": str(args.problem), "sampler": sampler.name, "seed": args.seed,
            "cost_model": args.cost_model, "train_config": settings}


def cmd_evaluate(args) -> int:
    model = load_model(args.model)
    meta = model.meta
    problem = get_problem(args.problem or meta.get("problem_source") or meta["problem"], eps_ref=float(meta.get("eps_ref", 0.05)))
    if problem.truth is None:
        raise ConfigError("problem", f"{problem.name} has no noise-free truth to evaluate against", "a problem with truth:")
    mis = misclassification(model, problem)
    t1, t1d = table1(model, problem), table1(model, problem, selector="daemon")
    doc = {"model": str(args.model), "problem": problem.name, "sampler": meta.get("sampler"), "seed": meta.get("seed"),
           "runs": meta.get("runs"), "cost": meta.get("cost"), "classifier": meta.get("classifier"), "misclassification": mis,
           "table1": {k: _finite(v) for k, v in t1.items()}, "table1_daemon": {k: _finite(v) for k, v in t1d.items()}}
    if args.json:
        _json_out(doc)
    else:
        print(f"{problem.name} ({meta.get('sampler')}, seed {meta.get('seed')}, {meta.get('runs')} runs, "
              f"cost {meta.get('cost', float('nan')):.1f})")
        print(f"  classifier: {_classifier_text(meta.get('classifier'))}")
        print(f"  misclassification on the 10,000-input test set: {100 * mis:.2f} %")
        print(f"  Table 1 ({t1['n']} random candidates, D = {t1['D']}): candidates {100 * t1['candidates']:.1f} %, "
              f"targets {100 * t1['targets']:.1f} % ({t1['no_target']} without a target)")
        print(f"  Table 1 with the daemon's selector (its default settings): targets {100 * t1d['targets']:.1f} % "
              f"({t1d['no_target']} without a target); {100 * t1d['valid_unchanged']:.0f} % of the truly valid "
              f"candidates pass unchanged (critic bound {t1d['error_bound']:.3f})")
    return 0


def _classifier_text(report: dict | None) -> str:
    """What ``meta.classifier`` says: the SVM's kind, the regression it was fitted to, or why not."""
    if not report:
        return "not recorded (a model from before the choice was recorded)"
    if report.get("kind") == "regression":
        parts = report.get("parts")
        if parts:  # an intersection (`training.classifier.fit_intersection`)
            each = ", ".join(f"{p['qoi']} {p['support_vectors']}" + (" warped" if "warp" in p else "") for p in parts)
            return (f"one SVM per QoI, valid where every one is, fitted to the regression '{report.get('source')}' "
                    f"(support vectors: {each})")
        warped = " in the inputs as it warped them" if "warp" in report else ""
        return f"an SVM fitted to the regression '{report.get('source')}'{warped}"
    why = report.get("why")
    return "the label-only SVM" + (f" ({why})" if why else " (requested)")


def _names(spec: str, known, what: str) -> list[str]:
    names = list(known) if spec == "all" else [n.strip() for n in spec.split(",") if n.strip()]
    bad = [n for n in names if n not in known and not n.endswith((".yaml", ".yml"))]
    if not names or bad:
        raise ConfigError(f"--{what}", f"{', '.join(bad) or spec!r} not known", "all, or a comma list of " + ", ".join(known))
    return names


def cmd_bench(args) -> int:
    from . import bench, equal_cost
    from .problems import BUILTIN

    problems = _names(args.problems, BUILTIN, "problems")
    samplers = _names(args.samplers, sorted(SAMPLERS), "samplers")
    if args.seeds < 1:
        raise ConfigError("--seeds", f"{args.seeds}", "a positive number of seeds, e.g. 10")
    if args.budget is not None and args.budget < 1:
        raise ConfigError("--budget", f"{args.budget} runs is no budget", "a positive number of runs")
    try:
        noises = [float(v) for v in str(args.noise).split(",")]
    except ValueError:
        raise ConfigError("--noise", f"{args.noise!r} is not a number or a comma list of numbers", "e.g. 0.05 or 0.01,0.05,0.1") from None
    if not all(v > 0 for v in noises):
        raise ConfigError("--noise", f"{args.noise}", "positive numbers")
    cells = [bench.Cell(prob, smp, seed, bench.budget_for(prob, get_problem(prob).dim, args.budget), noise, args.small)
             for prob in problems for smp in samplers + ([bench.REFERENCE] if args.reference else [])
             for seed in range(args.seeds) for noise in (noises if smp == "greedy" else noises[:1])]
    if args.jobs is not None and args.executor is not None:
        raise ConfigError("--jobs", "given with --executor", "one of them: --jobs N is --executor local:N")
    executor = args.executor or f"local:{args.jobs if args.jobs is not None else usable_cores()}"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "models").mkdir(exist_ok=True)
    bar = (not args.json) and sys.stderr.isatty()
    results = bench.run_bench(cells, executor, progress=bar, journal=out / "cells.jsonl", models_dir=out / "models")
    if args.equal_cost:  # then every other sampler again, stopped at the default's cost
        results += bench.run_bench(equal_cost.equal_cost_cells(results, DEFAULT_SAMPLER), executor, progress=bar,
                                   journal=out / "cells.jsonl")
    rows = equal_cost.compare(results, DEFAULT_SAMPLER) if args.equal_cost else []
    sections, appendix = {"equal_cost": rows}, (equal_cost.markdown(rows, DEFAULT_SAMPLER) if args.equal_cost else "")
    if args.fig15_model:  # Fig. 15 beside a chi-square detector (training/fig15.py)
        from . import fig15

        sections["fault_detection"], table = fig15.bench_section(args.fig15_model, args.fig15_seeds)
        appendix += "\n" + table
    doc = bench.write_outputs(out, results, DEFAULT_SAMPLER, sections, appendix)
    if args.json:
        _json_out(doc)
    else:
        print((out / "summary.md").read_text(), end="")
        print(f"cells, curves, summary, figures: {out}/cells.csv, curves.csv, cells.json, summary.md, *.png")
    return 0


def cmd_refine(args) -> int:
    from .flightdata import FlightDataSettings, check_quadrotor, flight_samples
    from .refine import RefineSettings, refine

    src, out = Path(args.model), Path(args.out)
    if out.is_dir():
        raise ConfigError("--out", f"{out} is a directory", "a file path, e.g. models/quadrotor-refined.mgm")
    if out.exists() and src.exists() and out.resolve() == src.resolve():
        raise ConfigError("--out", f"{out} is the model being refined", "a new file: the refined model is for review, never written over the one in use")
    model = load_model(src)
    check_quadrotor(model)
    meta = model.meta
    problem = get_problem(args.problem or meta.get("problem", "quadrotor"), cost_model=meta.get("cost_model", "monte_carlo"),
                          eps_ref=float(meta.get("eps_ref", 0.05)))
    settings = RefineSettings(supersede_radius=args.supersede_radius, sim_runs=args.sim_runs, seed=args.seed,
                              flight=FlightDataSettings(settle_s=args.settle_s, stride_s=args.stride_s), threads=usable_cores())
    flights = flight_samples(args.logs, model.box, settings.flight)
    result = refine(model, problem, flights, settings)
    save_model(result.model, out)
    doc = {"model": str(out), "from": str(src), "problem": problem.name, **result.summary}
    if args.json:
        _json_out(doc)
        return 0
    es = doc["error_stats"]
    fc = doc["flight_critic_error"]
    print(f"{src} + {len(args.logs)} log(s): {doc['flight_samples']} real runs ({100 * doc['flight_valid_share']:.1f} % valid) "
          f"joined {doc['simulation_runs']} simulation runs ({doc['simulation_source']}; {doc['superseded_runs']} superseded)")
    for lg in doc["logs"]:
        print(f"  {lg['log']}: {lg['rate_setpoints']} rate setpoints, {lg['settled_samples']} settled samples, "
              f"{lg['samples']} used ({lg.get('outside_box', 0)} outside the box){'; ' + lg['unreadable'] if lg['unreadable'] else ''}")
    print(f"  class changed on {100 * doc['box_changed_share']:.2f} % of the box (valid {100 * doc['box_valid_share']['before']:.1f} -> "
          f"{100 * doc['box_valid_share']['after']:.1f} %), on {100 * doc['flown_changed_share']:.2f} % of the flown region "
          f"(valid {100 * doc['flown_valid_share']['before']:.1f} -> {100 * doc['flown_valid_share']['after']:.1f} %)")
    for key in ("mean_err", "sigma_err", "q95_err", "r_err_max"):
        print(f"  critic {key}: {es['before'][key]} -> {es['after'][key]}")
    if fc:
        held = es["after_flight_held_out"]
        print(f"  critic error on the flight runs: old critic mean {fc['before']['mean_err']}, q95 {fc['before']['q95_err']}; "
              f"new critic held out mean {held['mean_err']}, q95 {held['q95_err']}")
    print(f"refined model written to {out} (for review: the daemon loads a model only at start)")
    return 0


def add_subcommands(sub) -> None:
    p = sub.add_parser("fit", help="train an envelope model (AK-MCS with a cover, Algorithm 1 or a baseline sampler) and write the model file",
                       description="Train an envelope model and write the model file. Built-in problems: "
                       "bar2, bar10, nonconvex, multimodal, disjoint2, disjoint4, quadrotor; or PROBLEM.yaml.")
    p.add_argument("--problem", required=True, help="built-in problem name or a PROBLEM.yaml")
    p.add_argument("--sampler", default=DEFAULT_SAMPLER, choices=sorted(SAMPLERS),
                   help=f"how inputs are chosen (default {DEFAULT_SAMPLER}: AK-MCS's U over a GP per QoI, with a "
                   "space-filling share and the adaptive tolerance; akmcs_fixed: the same with every run at sigma0, "
                   "better where a looser run costs no less, --cost-model iterative; sac: Algorithm 1)")
    p.add_argument("--budget", type=int, required=True, metavar="RUNS", help="number of simulation runs")
    p.add_argument("--budget-cost", type=float, default=None, metavar="COST", help="also stop once the total cost reaches this")
    p.add_argument("--converge", type=float, default=0.0, metavar="SHARE",
                   help="also stop once at most this share of a fixed check set changes class at 3 refits in a row (default 0: off)")
    p.add_argument("--seed", type=int, default=0, help="seed of everything random (default 0)")
    p.add_argument("--noise", type=float, default=0.05, metavar="SIGMA",
                   help="eps_ref: relative QoI noise of a run at the reference tolerance (default 0.05)")
    p.add_argument("--cost-model", default="monte_carlo", choices=COST_MODELS, help="cost of a run vs its tolerance")
    p.add_argument("--critic", default="qoi", choices=SHIPPED_CRITICS,
                   help="the critic the model file carries for the daemon: qoi (default; an MLP regression of the QoIs with "
                   "the known limits applied, certifies far more with few runs), qoi_distilled (the same MLP fitted to a Gaussian "
                   "process of the QoIs at many inputs) or reward (the paper's Q_theta)")
    p.add_argument("--classifier", default=DEFAULT_CLASSIFIER, choices=CLASSIFIERS,
                   help=f"the SVM the model ships (default {DEFAULT_CLASSIFIER}: fitted to a regression of the QoIs where "
                   "that beats the label SVM on held-out runs; paper: the label-only SVM of Algorithm 1)")
    p.add_argument("--no-sign-gate", action="store_true",
                   help="ship no sign gate: by default the model carries a Gaussian process per QoI on the runs, and the "
                   "daemon certifies a setpoint only where it is sure, by --sign-gate-k posterior sd, that every limit holds "
                   "(it refuses inputs far from every run, where the critic's error bound was never measured)")
    p.add_argument("--sign-gate-k", type=float, default=SIGN_GATE_K, metavar="K",
                   help=f"posterior sd the sign gate's margins must clear (default {SIGN_GATE_K:g}; larger is stricter far "
                   "from the runs and passes fewer setpoints unchanged; 0 trusts the process's mean)")
    p.add_argument("--sign-gate-sure-k", type=float, default=SIGN_GATE_SURE_K, metavar="K",
                   help=f"posterior sd at which the sign gate alone certifies a setpoint, without the critic's error bound "
                   f"(default {SIGN_GATE_SURE_K:g}; must be at least --sign-gate-k; 0: the bound is asked everywhere, "
                   "which refuses more safe setpoints near the boundary)")
    p.add_argument("--executor", default=None, metavar="local:N|dask://HOST:PORT",
                   help="where simulation runs execute: in process (default), N local worker processes, or an existing Dask "
                   "cluster's scheduler")
    p.add_argument("--batch", type=int, default=None, metavar="Q",
                   help="runs kept in flight at once (default: the executor's width; 1 in process). Q = 1 is the sequential "
                   "fit; with Q > 1 a new run is proposed as each one finishes, so the fit depends on the order they finish in")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="threads for the fits after the runs (the critic, the Gaussian processes, the K-fold models; default: "
                   "one per core). The model file is the same for every N")
    p.add_argument("--retries", type=int, default=2, help="times a failed, hung or orphaned run is run again before it is "
                   "recorded as failed (default 2)")
    p.add_argument("--run-timeout", type=float, default=None, metavar="S",
                   help="on an executor, a run with no result after S seconds counts as failed (default: none)")
    p.add_argument("--fresh", action="store_true", help="ignore (delete) the journal MODEL.journal.jsonl of an earlier, "
                   "interrupted fit instead of resuming from it")
    p.add_argument("--out", required=True, metavar="MODEL",
                   help="model file to write; every finished run is journaled beside it (MODEL.journal.jsonl), and the same "
                   "command after a crash re-runs none of them")
    p.add_argument("--json", action="store_true", help="print one JSON document, no progress bar")
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser("evaluate", help="misclassification against the noise-free truth, and the Table 1 pair")
    p.add_argument("model", metavar="MODEL")
    p.add_argument("--problem", default=None, help="evaluate on another problem of the same shape (default: the model's)")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("bench", help="every sampler on every problem over seeds: misclassification, runs and cost per cell",
                       description="Fit each (problem, sampler, seed) cell and evaluate it against the noise-free truth. "
                       "Then every other sampler once more, stopped at the default sampler's mean final cost (monte_carlo), for the "
                       "equal-cost comparison. Writes cells.csv, cells.json and summary.md to --out.")
    p.add_argument("--problems", default="bar2,quadrotor", help="comma list or all (default bar2,quadrotor)")
    p.add_argument("--samplers", default="all", help="comma list or all (default all)")
    p.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 of each cell (default 10)")
    p.add_argument("--budget", type=int, default=None, metavar="RUNS",
                   help="runs per fit (default: bar2 100, nonconvex and multimodal 150, bar10, disjoint4 and quadrotor 300, else 100 per input dimension)")
    p.add_argument("--noise", default="0.05", metavar="SIGMA[,SIGMA...]",
                   help="eps_ref (default 0.05); with a list, greedy runs at each (Fig. 6) and the others at the first")
    p.add_argument("--small", action="store_true",
                   help="quick cells (smaller pool, regression, critic and Table 1) to check the bench itself, not to measure")
    p.add_argument("--no-reference", dest="reference", action="store_false",
                   help="leave out gp_reference (anchors.md's GP regression of each QoI on a random design)")
    p.add_argument("--no-equal-cost", dest="equal_cost", action="store_false",
                   help="leave out the equal-cost comparison (every other sampler fitted again, stopped at the default "
                   "sampler's mean final monte_carlo cost; it about doubles the bench)")
    p.add_argument("--jobs", type=int, default=None, help="fits at once in local worker processes (default: one per core); "
                   "the same as --executor local:N")
    p.add_argument("--executor", default=None, metavar="local:N|dask://HOST:PORT",
                   help="where the cells run: N local worker processes, or an existing Dask cluster's scheduler")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for cells.jsonl (as they finish; cells already there "
                   "are not recomputed), cells.csv, curves.csv, cells.json, summary.md and the PNGs")
    p.add_argument("--fig15-model", default=None, metavar="MODEL", help="also run Fig. 15 (fault detection) on this quadrotor model")
    p.add_argument("--fig15-seeds", type=int, default=50, help="streams of Fig. 15 (default 50)")
    p.add_argument("--json", action="store_true", help="print one JSON document, no progress bar")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("refine", help="refit the envelope with real flight data from logs; writes a new model file for review",
                       description="Join the real runs in flight logs (the measured attitude with each settled offboard body-rate "
                       "setpoint, and the gyro's answer) to the model's simulation runs, refit the classifier and the critic, "
                       "recompute the detector's error statistics and write a new model file, with a summary of the change. "
                       "The daemon never changes its model in flight.")
    p.add_argument("model", metavar="MODEL")
    p.add_argument("logs", nargs="+", metavar="LOG", help=".tlog or DataFlash .bin/.log files")
    p.add_argument("--out", required=True, metavar="MODEL2", help="the new model file (not MODEL)")
    p.add_argument("--problem", default=None, help="the simulator's problem (default: the model's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the refit (default 0)")
    p.add_argument("--supersede-radius", type=float, default=0.1, metavar="D",
                   help="leave out simulation runs this close to a real run, normalized input space (default 0.1)")
    p.add_argument("--sim-runs", type=int, default=None, metavar="N",
                   help="uniform simulation runs when the model's fit cannot be re-run (default: the model's run count)")
    p.add_argument("--settle-s", type=float, default=0.3, metavar="S", help="a setpoint counts once held this long (default 0.3)")
    p.add_argument("--stride-s", type=float, default=0.05, metavar="S", help="at most one real run per this much log time (default 0.05)")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=cmd_refine)
