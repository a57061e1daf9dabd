"""Where simulation runs (and bench cells) execute: in this process, local worker processes, or a
Dask cluster; and `in_threads`, where a fit's own work after the runs does.

    inline            in this process, one at a time (no ``--executor``, or ``local:1``)
    local:N           a ``concurrent.futures.ProcessPoolExecutor`` of N worker processes (forkserver)
    dask://HOST:PORT  an existing Dask ``distributed`` scheduler, through ``Client.get_executor()``

`open_executor` yields a `RunPool`: the ``concurrent.futures.Executor`` (``None`` inline), how many
runs it executes at once, and `RunPool.restart` for when a worker died under it (a process pool
whose worker is killed is broken for good and must be replaced; a Dask cluster reschedules the
run itself and needs nothing).

What a worker needs: the same Python packages as the driver (``mavguard`` with its ``training``
package, and for ``dask://`` the ``distributed`` package at the scheduler's version), and whatever
a user's simulator imports. What it may not assume: the driver's working directory. A YAML
problem's external command runs in the YAML's folder given as an absolute path, or in a copy of
that folder shipped with the run when the folder does not exist on the worker
(`training.problem_spec.ExternalSimulator`).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import warnings
from contextlib import contextmanager
from typing import Callable

from mavguard.errors import ConfigError

EXECUTORS = "local:N, dask://HOST:PORT"


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask where the system has one): the default
    width of ``bench --jobs`` and of ``fit --threads``."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def in_threads(tasks, threads: int = 1, finished=None) -> list:
    """The results of calling each of ``tasks`` (no arguments), in order, on up to ``threads``
    threads at once; ``finished(k)``, if given, is called when ``k`` of them have. The first task
    to raise stops the rest (those not started are cancelled; a running fit cannot be stopped
    and is waited for), and so does Ctrl-C.

    Ours, for the fits after a fit's runs (`training.trainer.fit`): they are independent and
    seeded each, so their results do not depend on the threads, and numpy's and LAPACK's kernels
    release the GIL, so two threads share the work (quadrotor sac@300, one BLAS thread: the whole
    fit 62 s on one, 47 s on two)."""
    finished = finished or (lambda k: None)
    if threads <= 1 or len(tasks) <= 1:
        results = []
        for task in tasks:
            results.append(task())
            finished(len(results))
        return results
    from sklearn.exceptions import ConvergenceWarning

    pool = cf.ThreadPoolExecutor(min(threads, len(tasks)))
    # each fit ignores ConvergenceWarning inside ``warnings.catch_warnings``, which is not thread-safe:
    # two of them entered and left on two threads can restore each other's filters; this one, held
    # for the whole pool, stays in force whatever they do
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        try:
            futures = [pool.submit(task) for task in tasks]
            for k, future in enumerate(cf.as_completed(futures), 1):
                future.result()  # raises the task's exception
                finished(k)
            return [f.result() for f in futures]
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


class RunPool:
    """An executor, its width, and the factory that replaces it when one of its workers died."""

    def __init__(self, make: Callable[[], cf.Executor] | None, width: int, spec: str):
        self._make = make
        self.spec = spec
        self.width = width
        self.executor = make() if make is not None else None
        self.restarts = 0

    @property
    def inline(self) -> bool:
        return self.executor is None

    def restart(self) -> None:
        """Replace a broken process pool by a fresh one (its other runs are resubmitted by the caller)."""
        if self._make is None:
            return
        self.executor.shutdown(wait=False, cancel_futures=True)
        self.executor = self._make()
        self.restarts += 1

    def close(self) -> None:
        if self.executor is not None:
            self.executor.shutdown(wait=False, cancel_futures=True)


def parse_executor(spec: str | None) -> tuple[str, int | str | None]:
    """``(kind, argument)`` of an executor spec: ``("inline", None)``, ``("local", N)``, ``("dask", address)``."""
    if spec is None or spec in ("inline", "local:1", "local:0"):
        return "inline", None
    if spec.startswith("local:"):
        try:
            n = int(spec.split(":", 1)[1])
        except ValueError:
            raise ConfigError("executor", f"{spec!r}: N is not an integer", EXECUTORS) from None
        if n < 0:
            raise ConfigError("executor", f"{spec!r}: N is negative", EXECUTORS)
        return "local", n
    if spec.startswith("dask://"):
        address = spec[len("dask://"):]
        if not address:
            raise ConfigError("executor", f"{spec!r} names no scheduler", "dask://HOST:PORT")
        return "dask", "tcp://" + address if "://" not in address else address
    raise ConfigError("executor", f"{spec!r} is not an executor", EXECUTORS)


#: What the fork server imports once, so that a worker forked from it starts with them loaded.
#: ``__main__`` is the driver's script when it has a path (spawn's way of preloading it); a main
#: module run by name (``python -m training.cli``) is not preloaded: runpy re-runs it in every
#: worker and warns when it is already imported, and its imports beyond these take ~40 ms.
PRELOAD = ["__main__", "training.dispatch", "training.problem_spec"]


def _worker_context():
    """The multiprocessing context of a local pool's workers: never ``fork`` (the driver holds torch
    and maybe threads; a forked copy of them can deadlock). ``forkserver`` where the platform has
    it: a clean server process, started once per driver, imports `PRELOAD` and forks each worker
    from itself, so a worker starts in milliseconds instead of starting Python and importing numpy
    (a pool of 8 ran its first trivial task after 0.2 s, 0.03 s for a later pool; ``spawn``: 2.8 s,
    under a load of 6 on 2 cores). Elsewhere ``spawn``. Where runs execute changes nothing they compute."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)  # read when the server starts; later calls are no-ops then
    return ctx


def _process_pool(n: int) -> Callable[[], cf.Executor]:
    return lambda: cf.ProcessPoolExecutor(max_workers=n, mp_context=_worker_context())


@contextmanager
def open_executor(spec: str | None):
    """The `RunPool` named by ``spec`` (see the module docstring); closed on exit."""
    kind, arg = parse_executor(spec)
    if kind == "inline":
        pool = RunPool(None, 1, "inline")
        yield pool
        return
    if kind == "local":
        pool = RunPool(_process_pool(int(arg)), int(arg), spec)
        try:
            yield pool
        finally:
            pool.close()
        return
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError("executor", "dask:// needs the 'distributed' package", "pip install 'mavguard[dask]'") from None
    try:
        client = Client(arg, timeout="20s")
    except OSError as exc:
        raise ConfigError("executor", f"cannot reach the Dask scheduler at {arg}: {exc}",
                          "the address a running `dask scheduler` prints, e.g. dask://127.0.0.1:8786") from None
    try:
        width = max(1, sum(client.nthreads().values()))
        # pure=False: two runs of the same input (a retry) are two runs, not one cached result
        pool = RunPool(lambda: client.get_executor(pure=False), width, spec)
        yield pool
    finally:
        client.close()
