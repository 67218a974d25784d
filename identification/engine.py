"""Many independent fits at once: one executor interface (issue 14, item 3).

Multi-start, profile likelihood points and model variants are independent fits. They
run through an `Executor`, whose only operation is ``map(fn, tasks)`` (results in
task order; ``on_done(k, result)``, where given, is called here as each task ends, in the
order they end, so that a long batch can say how far it is), on one of three engines, in
the manner of pyPESTO's ``engine/``:

* `SerialExecutor`: in this process, one after the other (the reference; also what
  a single core gets);
* `ProcessExecutor`: a local pool of processes, one per core by default. The
  processes are *spawned*, not forked (a forked JAX runtime deadlocks), and each runs
  ``initializer`` once: the entry point's settings (float64, compiled loops, the
  persistent compile cache; `identification.cli.worker.init_worker`);
* `DaskExecutor`: a Dask distributed cluster at a scheduler address (``--scheduler``
  or ``$IEHA_SCHEDULER``). Dask is the existing engine for Python task graphs, and it
  runs the same code from a laptop to a cluster. It is an optional extra
  (``pip install -e ".[cluster]"``).

``fn`` must be a module-level function and the tasks picklable. Each worker process
compiles a problem once and keeps the compiled program for every later task of the
same problem (`worker_cache`), so a worker pays the compile once, not per task.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
from typing import Any, Callable, Protocol, Sequence

SCHEDULER_ENV = "IEHA_SCHEDULER"

_WORKER_CACHE: dict = {}


def worker_cache() -> dict:
    """This process's cache of compiled programs (a dict for `stages.fit`'s
    ``compile_cache``), kept for the life of the worker process.

    A cache, not state: what it holds is a pure function of its keys (a problem's
    fingerprint), so results never depend on which tasks a worker ran before.
    """
    return _WORKER_CACHE


class Executor(Protocol):
    """Runs independent tasks: ``map(fn, tasks) -> [fn(t) for t in tasks]``."""

    name: str
    workers: int

    def map(self, fn: Callable[[Any], Any], tasks: Sequence[Any],
            on_done: Callable[[int, Any], None] | None = None) -> list: ...

    def close(self) -> None: ...


class SerialExecutor:
    """Tasks one after the other in this process."""

    name = "serial"
    workers = 1

    def map(self, fn, tasks, on_done=None):
        out = []
        for k, t in enumerate(tasks):
            out.append(fn(t))
            if on_done is not None:
                on_done(k, out[-1])
        return out

    def close(self):
        pass


class ProcessExecutor:
    """A pool of spawned local processes (one per core by default)."""

    name = "local processes"

    def __init__(self, workers: int | None = None, initializer: Callable[[], None] | None = None):
        self.workers = int(workers or os.cpu_count() or 1)
        self._pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
            initializer=initializer)

    def map(self, fn, tasks, on_done=None):
        if on_done is None:
            return list(self._pool.map(fn, tasks))
        futures = {self._pool.submit(fn, t): k for k, t in enumerate(tasks)}
        return _in_order(futures, concurrent.futures.as_completed(futures), on_done)

    def close(self):
        self._pool.shutdown(wait=True, cancel_futures=True)


class DaskExecutor:
    """Tasks on a Dask distributed cluster (``address``: its scheduler, or a `Client`)."""

    name = "dask"

    def __init__(self, address, initializer: Callable[[], None] | None = None):
        try:
            from distributed import Client
        except ImportError:  # pragma: no cover - depends on the optional extra
            raise RuntimeError("a Dask scheduler was named, but dask[distributed] is not installed: "
                               "pip install -e \".[cluster]\"") from None
        self._own = not isinstance(address, Client)
        self._client = Client(address, set_as_default=False) if self._own else address
        if initializer is not None:
            # Every current worker runs it once now; it is idempotent, so a task may also
            # call it (a worker that joins later).
            self._client.run(initializer)
        self._initializer = initializer
        self.workers = max(len(self._client.scheduler_info().get("workers", {})), 1)

    def map(self, fn, tasks, on_done=None):
        # pure=False: equal tasks are still separate runs (their results are not shared
        # by key), exactly as in the serial engine.
        futures = self._client.map(_call_initialised, [(self._initializer, fn, t) for t in tasks],
                                   pure=False)
        if on_done is None:
            return self._client.gather(futures)
        from distributed import as_completed

        # as_completed finds its event loop on the default client unless given one, and
        # this executor's client is not made the default (set_as_default=False).
        return _in_order({f: k for k, f in enumerate(futures)}, as_completed(futures, loop=self._client.loop), on_done)

    def close(self):
        if self._own:
            self._client.close()


def _in_order(index_of: dict, finished, on_done: Callable[[int, Any], None]) -> list:
    """The results of the futures in ``index_of`` (future -> task index) in task order,
    ``on_done`` called as each of ``finished`` (the futures in the order they end) ends;
    a task's exception is raised when its future ends."""
    out: dict[int, Any] = {}
    for future in finished:
        k = index_of[future]
        out[k] = future.result()
        on_done(k, out[k])
    return [out[k] for k in range(len(index_of))]


def _call_initialised(job):
    initializer, fn, task = job
    if initializer is not None:
        initializer()
    return fn(task)


def make_executor(scheduler: str | None = None, *, workers: int | None = None,
                  initializer: Callable[[], None] | None = None) -> Executor:
    """The executor for a command: Dask when ``scheduler`` (or ``$IEHA_SCHEDULER``) names
    one, else a local process pool of ``workers`` (default: one per core), or serial
    when that is a single worker."""
    address = scheduler or os.environ.get(SCHEDULER_ENV) or None
    if address:
        return DaskExecutor(address, initializer=initializer)
    n = int(workers or os.cpu_count() or 1)
    if n <= 1:
        return SerialExecutor()
    return ProcessExecutor(n, initializer=initializer)
