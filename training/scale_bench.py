"""How training scales with runs in flight (issue 15's must-show): a simulator that takes a fixed
wall time per run, fitted with each sampler on each executor, timed.

    python -m training.scale_bench [--runs 64] [--sleep-s 0.5] [--samplers sac,random]
                                   [--executors inline,local:8,dask:4] [--repeats N] [--json]

The simulator is a YAML problem whose external command (``python3 sim.py``, written to a temporary
folder) sleeps ``--sleep-s`` and then returns the 2-segment bar's compliance ``0.5/E1 + 0.5/E2``
(limit 0.2), so a run costs wall time and next to no CPU. Executors:

    inline     in the driver, one run at a time (q = 1: the sequential fit)
    local:N    ``--executor local:N``: N spawned worker processes, q = N
    dask:N     a real ``distributed.LocalCluster(n_workers=N, threads_per_worker=1, processes=True,
               host="127.0.0.1")`` started in a child process (not timed: it stands for an existing
               cluster; in the driver its scheduler's CPU would count as the driver's), passed as
               ``--executor dask://HOST:PORT``, q = N

Each cell times the whole loop (`training.algorithm1.run`, budget = ``--runs``; with ``--whole-fit``
`training.trainer.fit`, which adds the shipped critic, cross-validation and the regression SVM
after the loop) from opening the executor to closing it, as ``mavguard-train fit`` does: wall time,
its ratio to the same repeat's inline cell of the same sampler, and the driver's own CPU time
(``time.process_time``: the driver process alone, not the simulator's processes nor the workers),
and ``driver_busy`` = driver CPU / wall: near the driver's share of a core under the machine's load
(about cores / load average), the driver was computing whenever it got the CPU, and the fit is
bound by the driver, not by the runs.
Repeats are interleaved (repeat 1 of every cell, then repeat 2, ...) so that a change in machine
load hits every cell alike; the 1-minute load average is recorded with each cell. A table on
stdout (or ``--json``: one document), progress lines on stderr. Timings are measurements, never
asserted anywhere.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SIM = r'''
"""scale_bench's simulator: sleep, then the 2-segment bar's compliance."""
import json, sys, time
req = json.load(sys.stdin)
e1, e2 = req["input"]
time.sleep(SLEEP_S)
json.dump({"qois": [0.5 / e1 + 0.5 / e2], "cost": 1.0}, sys.stdout)
'''

YAML = """name: scale_sim
inputs:
  - {name: E1, lower: 1.0, upper: 10.0}
  - {name: E2, lower: 1.0, upper: 10.0}
qois: [u]
limits:
  - {qoi: u, kind: max, value: 0.2}
simulator:
  command: [python3, sim.py]
  timeout_s: 120
"""


def write_problem(folder: Path, sleep_s: float) -> Path:
    """The YAML problem and its sleeping simulator in ``folder``; returns the YAML's path."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "sim.py").write_text(SIM.replace("SLEEP_S", repr(float(sleep_s))))
    path = folder / "problem.yaml"
    path.write_text(YAML)
    return path


def parse_spec(spec: str) -> tuple[str, int]:
    """``("inline", 1)``, ``("local", N)`` or ``("dask", N)`` of an executor column."""
    if spec == "inline":
        return "inline", 1
    kind, _, n = spec.partition(":")
    if kind not in ("local", "dask") or not n.isdigit() or int(n) < 1:
        raise SystemExit(f"scale_bench: executor {spec!r} is not inline, local:N or dask:N")
    return kind, int(n)


#: Run by a child process: a LocalCluster whose scheduler lives there, not in the driver (whose CPU
#: time would then count the scheduler's, every later cell's too); its address on stdout; closed at EOF.
CLUSTER = """
import sys, distributed
n = int(sys.argv[1])
with distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                              dashboard_address=None) as lc:
    with distributed.Client(lc) as client:
        client.wait_for_workers(n, timeout=120)
    print(lc.scheduler_address, flush=True)
    sys.stdin.read()
"""


@contextlib.contextmanager
def dask_cluster(n: int):
    """A loopback LocalCluster of ``n`` single-threaded worker processes, scheduler included, in a
    child process (an existing cluster, as far as the driver can tell); yields its ``dask://`` address."""
    proc = subprocess.Popen([sys.executable, "-c", CLUSTER, str(n)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True)
    try:
        address = proc.stdout.readline().strip()
        if "://" not in address:
            raise RuntimeError(f"the {n}-worker LocalCluster did not start (exit status {proc.poll()})")
        yield "dask://" + address.split("://", 1)[1]
    finally:
        proc.stdin.close()
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def time_cell(yaml: Path, sampler_name: str, executor: str | None, runs: int, seed: int, whole_fit: bool) -> dict:
    """One fit, timed: wall and driver CPU seconds from opening the executor to closing it."""
    from .algorithm1 import TrainConfig, run
    from .executors import open_executor
    from .problem_spec import load_problem
    from .samplers import make_sampler
    from .trainer import fit

    problem = load_problem(yaml)
    sampler = make_sampler(sampler_name)
    load = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    with open_executor(executor) as pool:
        config = TrainConfig(budget_runs=runs, batch=pool.width)
        res = (fit if whole_fit else run)(problem, sampler, config, seed=seed, executor=pool)
        width = pool.width
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"wall_s": wall, "driver_cpu_s": cpu, "driver_busy": cpu / wall, "runs": int(res.runs), "batch": config.batch,
            "width": width, "failed_runs": len(res.history.failed), "load_1min": load}


def _stats(xs: list[float]) -> dict:
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs), "n": len(xs)}


def summarize(cells: list[dict], samplers: list[str], executors: list[str]) -> list[dict]:
    """Per sampler x executor: median and spread of the wall time, its ratio to inline, driver CPU."""
    rows = []
    for s in samplers:
        for e in executors:
            mine = [c for c in cells if c["sampler"] == s and c["executor"] == e]
            if not mine:
                continue
            row = {"sampler": s, "executor": e, "wall_s": _stats([c["wall_s"] for c in mine]),
                   "driver_cpu_s": _stats([c["driver_cpu_s"] for c in mine]),
                   "driver_busy": _stats([c["driver_busy"] for c in mine])}
            ratios = [c["ratio_to_inline"] for c in mine if c["ratio_to_inline"] is not None]
            row["ratio_to_inline"] = _stats(ratios) if ratios else None
            rows.append(row)
    return rows


def bench(runs: int, sleep_s: float, samplers: list[str], executors: list[str], repeats: int, seed: int = 0,
          whole_fit: bool = False, log=None) -> dict:
    """Every sampler on every executor, ``repeats`` times interleaved; the document ``--json`` prints."""
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    kinds = {e: parse_spec(e) for e in executors}
    from .sac import StatelessSAC

    StatelessSAC(2)  # its optimizers import much of torch (seconds): not the first cell's to pay
    cells = []
    with tempfile.TemporaryDirectory(prefix="scale_bench_") as tmp, contextlib.ExitStack() as stack:
        yaml = write_problem(Path(tmp) / "sim", sleep_s)
        address = {}
        for e, (kind, n) in kinds.items():
            if kind == "dask":
                log(f"starting a {n}-worker Dask LocalCluster for {e}")
                address[e] = stack.enter_context(dask_cluster(n))
        for rep in range(repeats):
            for s in samplers:
                inline_wall = None
                for e in executors:
                    kind, n = kinds[e]
                    spec = None if kind == "inline" else (f"local:{n}" if kind == "local" else address[e])
                    cell = {"sampler": s, "executor": e, "repeat": rep,
                            **time_cell(yaml, s, spec, runs, seed, whole_fit)}
                    if kind == "inline":
                        inline_wall = cell["wall_s"]
                    cell["ratio_to_inline"] = None if inline_wall is None else cell["wall_s"] / inline_wall
                    cells.append(cell)
                    ratio = "" if cell["ratio_to_inline"] is None else f", {cell['ratio_to_inline']:.3f} of inline"
                    log(f"repeat {rep + 1}/{repeats} {s} {e}: {cell['runs']} runs in {cell['wall_s']:.2f} s{ratio}, "
                        f"driver CPU {cell['driver_cpu_s']:.2f} s, load {cell['load_1min']:.2f}")
    return {"runs": runs, "sleep_s": sleep_s, "seed": seed, "repeats": repeats, "whole_fit": whole_fit,
            "samplers": samplers, "executors": executors, "cpu_count": os.cpu_count(), "cells": cells,
            "summary": summarize(cells, samplers, executors)}


def format_table(doc: dict) -> str:
    """The summary as a fixed-width table: medians with [min, max] over the repeats."""
    def span(st, fmt):
        return "-" if st is None else f"{st['median']:{fmt}} [{st['min']:{fmt}}, {st['max']:{fmt}}]"

    head = (f"{doc['runs']} runs of a {doc['sleep_s']:g} s simulator, {doc['repeats']} repeats, "
            f"{'the whole fit' if doc['whole_fit'] else 'the loop (algorithm1.run)'}; median [min, max]")
    lines = [head, f"{'sampler':<10} {'executor':<10} {'wall s':<24} {'ratio to inline':<24} {'driver CPU s':<24} "
                   f"{'driver busy':<20}"]
    for r in doc["summary"]:
        lines.append(f"{r['sampler']:<10} {r['executor']:<10} {span(r['wall_s'], '.2f'):<24} "
                     f"{span(r['ratio_to_inline'], '.3f'):<24} {span(r['driver_cpu_s'], '.2f'):<24} "
                     f"{span(r['driver_busy'], '.2f'):<20}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m training.scale_bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=64, help="simulation runs per fit (default 64)")
    p.add_argument("--sleep-s", type=float, default=0.5, help="wall time of one simulator run (default 0.5)")
    p.add_argument("--samplers", default="sac,random", help="comma list (default sac,random)")
    p.add_argument("--executors", default="inline,local:8,dask:4",
                   help="comma list of inline, local:N, dask:N (default inline,local:8,dask:4); ratios need inline first")
    p.add_argument("--repeats", type=int, default=1, help="repeats of every cell, interleaved (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of every fit (default 0)")
    p.add_argument("--whole-fit", action="store_true", help="time training.trainer.fit (loop + shipped critic + "
                   "cross-validation + regression SVM) instead of the loop alone")
    p.add_argument("--json", action="store_true", help="print one JSON document instead of the table")
    args = p.parse_args(argv)
    from .samplers import SAMPLERS

    samplers = [s for s in args.samplers.split(",") if s]
    executors = [e for e in args.executors.split(",") if e]
    for s in samplers:
        if s not in SAMPLERS:
            p.error(f"unknown sampler {s!r} (known: {', '.join(sorted(SAMPLERS))})")
    if args.runs < 1 or args.repeats < 1 or args.sleep_s < 0:
        p.error("--runs and --repeats must be positive, --sleep-s not negative")
    for e in executors:
        parse_spec(e)
    doc = bench(args.runs, args.sleep_s, samplers, executors, args.repeats, args.seed, args.whole_fit)
    if args.json:
        json.dump(doc, sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print(format_table(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
