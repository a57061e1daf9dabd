"""Simulation runs in flight: submitted to an executor, retried when they fail, taken back one at a
time as they finish, and journaled.

`Dispatcher.submit` starts a `PendingRun`; `Dispatcher.next_done` returns the next finished one as
an `Outcome`. What "next" means:

- runs an earlier driver finished (the `training.journal.Journal`) come back first, in the order it
  took them in, without being run again; each must be a run the loop has just submitted again
  with the same input (`JournalError` otherwise), which holds because the loop is deterministic
  given the order in which runs finish (runs past ``max_runs``, a smaller budget, are skipped);
- inline (no executor) the oldest pending run is run now;
- on an executor, the first to finish (``concurrent.futures.wait(FIRST_COMPLETED)``); of runs that
  finished together, the one submitted first.

A run that raises, or outlives ``timeout_s`` on an executor, is submitted again, up to
``retries`` more times; then its `Outcome` is failed, with the last error. A worker process that
dies breaks a local process pool: the pool is replaced (`training.executors.RunPool.restart`) and
every run that was on it is submitted again, each counting an attempt (which of them killed the
worker cannot be told). A run past its timeout cannot be stopped on a worker: it is abandoned and
keeps that worker busy until it returns (an external command's own ``timeout_s`` does kill it).
"""

from __future__ import annotations

import concurrent.futures as cf
import time
from collections import deque
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field

import numpy as np

from .journal import Journal, JournalError
from .problem import Problem


@dataclass
class PendingRun:
    """One simulation run: its place in submission order, input (unit and physical), tolerance, the
    critic's estimate before it, and its noise seed."""

    index: int
    x_unit: np.ndarray
    a: np.ndarray
    eps: float
    rbar_before: float
    seed: list
    attempts: int = 0
    errors: list = field(default_factory=list)
    future: object = None
    started_s: float = 0.0


@dataclass
class Outcome:
    """A finished run: its QoIs and cost, or (``qois is None``) the error it failed with."""

    run: PendingRun
    qois: np.ndarray | None
    cost: float
    replayed: bool = False

    @property
    def failed(self) -> bool:
        return self.qois is None

    def record(self) -> dict:
        """The run as the journal and the model's training record hold it."""
        r = self.run
        doc = {"index": r.index, "status": "failed" if self.failed else "ok", "x_unit": r.x_unit,
               "a": r.a.reshape(-1), "eps": r.eps, "attempts": r.attempts, "errors": list(r.errors)}
        if self.failed:
            doc["error"] = r.errors[-1] if r.errors else "unknown"
        else:
            doc["qois"] = self.qois
            doc["cost"] = self.cost
        return doc


def simulate(simulator, a: np.ndarray, eps: float, seed) -> tuple[np.ndarray, float]:
    """One run of ``simulator`` (top level, so a worker process can unpickle it)."""
    res = simulator.run(a, np.array([eps]), np.random.default_rng(seed))
    return np.asarray(res.qois, float)[0], float(np.asarray(res.cost, float)[0])


class Dispatcher:
    """The runs in flight of one fit (see the module docstring)."""

    def __init__(self, problem: Problem, pool=None, retries: int = 2, timeout_s: float | None = None,
                 journal: Journal | None = None, max_runs: int | None = None, clock=time.monotonic):
        self.problem = problem
        self.pool = pool
        self.retries = retries
        self.timeout_s = timeout_s
        self.journal = journal
        self._clock = clock
        self._replay = None
        if journal is not None:  # a smaller run budget than the journal's: its later runs never come
            self._replay = deque(e for e in journal.replay() if max_runs is None or e["index"] < max_runs)
        self._journaled = {e["index"] for e in self._replay} if journal is not None else set()
        self._flight: dict[int, PendingRun] = {}
        self._ready: deque[Outcome] = deque()
        self.replayed = 0

    @property
    def in_flight(self) -> int:
        """Runs submitted and not yet handed back (finished ones waiting their turn count)."""
        return len(self._flight) + len(self._ready)

    def pending_x_unit(self, dim: int) -> np.ndarray:
        """The inputs of the runs in flight, ``(m, dim)``, in submission order."""
        runs = sorted([*self._flight.values(), *(o.run for o in self._ready)], key=lambda r: r.index)
        return np.asarray([r.x_unit for r in runs], float).reshape(-1, dim)

    @property
    def _live(self) -> bool:
        return self.pool is not None and not self.pool.inline

    def submit(self, run: PendingRun) -> None:
        self._flight[run.index] = run
        if run.index not in self._journaled and self._live:
            self._start(run)

    def _start(self, run: PendingRun) -> None:
        run.attempts += 1
        run.started_s = self._clock()
        run.future = self.pool.executor.submit(simulate, self.problem.simulator, run.a, run.eps, run.seed)

    def next_done(self) -> Outcome:
        """The next finished run (journaled ones first); raises `JournalError` if the journal's next
        run is not one in flight."""
        if self._replay:
            return self._next_replayed()
        out = self._next_inline() if not self._live else self._next_live()
        if self.journal is not None:
            self.journal.append(out.record())
        return out

    def _next_replayed(self) -> Outcome:
        e = self._replay.popleft()
        run = self._flight.pop(e["index"], None)
        if run is None or not np.array_equal(np.asarray(e["x_unit"], float), run.x_unit):
            raise JournalError(self.journal.path, f"run {e['index']} is not the one this fit proposes at that point")
        run.attempts = int(e["attempts"])
        run.errors = list(e.get("errors", []))
        self.replayed += 1
        if e["status"] == "failed":
            return Outcome(run, None, float("nan"), replayed=True)
        return Outcome(run, np.asarray(e["qois"], float), float(e["cost"]), replayed=True)

    def _next_inline(self) -> Outcome:
        run = self._flight.pop(min(self._flight))
        while True:
            run.attempts += 1
            try:
                qois, cost = simulate(self.problem.simulator, run.a, run.eps, run.seed)
                return Outcome(run, qois, cost)
            except Exception as exc:  # a user's simulator may raise anything; retried, then recorded
                run.errors.append(f"{type(exc).__name__}: {exc}")
                if run.attempts > self.retries:
                    return Outcome(run, None, float("nan"))

    def _next_live(self) -> Outcome:
        while not self._ready:
            live = {r.future: r for r in self._flight.values() if r.future is not None}
            if not live:  # cannot happen while the loop asks only with runs in flight
                raise RuntimeError("no run is in flight to wait for")
            wait_s = None
            if self.timeout_s is not None:
                wait_s = max(0.0, min(r.started_s + self.timeout_s for r in live.values()) - self._clock())
            done, _ = cf.wait(live, timeout=wait_s, return_when=cf.FIRST_COMPLETED)
            broken = False
            for run in sorted((live[f] for f in done), key=lambda r: r.index):
                try:
                    qois, cost = run.future.result()
                except BrokenProcessPool:
                    broken = True
                except Exception as exc:  # a user's simulator may raise anything; retried, then recorded
                    self._retry_or_fail(run, f"{type(exc).__name__}: {exc}")
                else:
                    del self._flight[run.index]
                    self._ready.append(Outcome(run, qois, cost))
            if broken:
                self._restart_pool()
            if self.timeout_s is not None:
                now = self._clock()
                for run in sorted(self._flight.values(), key=lambda r: r.index):
                    if not run.future.done() and now - run.started_s >= self.timeout_s:
                        run.future.cancel()
                        self._retry_or_fail(run, f"no result within the run timeout of {self.timeout_s:g} s")
        return self._ready.popleft()

    def _retry_or_fail(self, run: PendingRun, error: str) -> None:
        run.errors.append(error)
        if run.attempts > self.retries:
            del self._flight[run.index]
            self._ready.append(Outcome(run, None, float("nan")))
        else:
            self._start(run)

    def _restart_pool(self) -> None:
        """A worker died and broke the process pool: a fresh pool, and every run that was on it
        submitted again or, out of retries, failed."""
        self.pool.restart()
        for run in sorted(self._flight.values(), key=lambda r: r.index):
            if run.future is not None:
                self._retry_or_fail(run, "the worker process running it died")

    def cancel_all(self) -> list[PendingRun]:
        """Give up the runs in flight (the loop has stopped); returns them."""
        runs = [self._flight[i] for i in sorted(self._flight)] + [o.run for o in self._ready]
        self._ready.clear()
        for r in runs:
            if r.future is not None:
                r.future.cancel()
        self._flight.clear()
        return runs
