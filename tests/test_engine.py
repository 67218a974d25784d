"""The executors of identification/engine.py: the serial run, a local process pool and
a Dask LocalCluster (2 workers on the loopback interface) give the same results."""

import os

import numpy as np
import pytest

from identification.cli.worker import init_worker
from identification.engine import DaskExecutor, ProcessExecutor, SerialExecutor, make_executor, worker_cache


def steady_flow_task(task):
    """A small JAX computation in the worker: float64 must be on (init_worker), and the
    worker's cache keeps its compiled function between tasks."""
    import jax
    import jax.numpy as jnp

    from ieha_jax import Params, delivered_flow

    cache = worker_cache()
    f = cache.get("flow")
    if f is None:
        f = cache["flow"] = jax.jit(lambda K, P: delivered_flow(3e-4, 300.0, P, Params(K_leak=K)))
        cache["compiled_here"] = 0
    cache["compiled_here"] += 1
    K, P = task
    q = f(jnp.asarray(K), jnp.asarray(P))
    return float(q), str(q.dtype), os.getpid()


TASKS = [(k, p) for k in (2e-14, 8e-14) for p in (1e6, 5e6, 1e7)]


def _values(results):
    return [r[:2] for r in results]


@pytest.mark.slow
def test_serial_pool_and_dask_agree():
    pytest.importorskip("distributed")
    from distributed import Client, LocalCluster

    serial = _values(SerialExecutor().map(steady_flow_task, TASKS))
    assert all(dtype == "float64" for _, dtype in serial)
    pool = ProcessExecutor(2, initializer=init_worker)
    try:
        got_pool = pool.map(steady_flow_task, TASKS)
    finally:
        pool.close()
    assert _values(got_pool) == serial
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        with Client(cluster) as client:
            dask = DaskExecutor(client, initializer=init_worker)
            assert dask.workers == 2
            got = dask.map(steady_flow_task, TASKS)
            dask.close()
        # By address, as `ieha fit --scheduler` makes it, with no default client about: its
        # own (on_done's as_completed once looked for a default client and found none).
        by_address, ended = DaskExecutor(cluster.scheduler_address, initializer=init_worker), []
        again = by_address.map(steady_flow_task, TASKS, on_done=lambda k, r: ended.append(k))
        by_address.close()
    assert _values(got) == serial and _values(again) == serial
    assert sorted(ended) == list(range(len(TASKS)))
    assert len({pid for *_, pid in got}) >= 1


def test_make_executor(monkeypatch):
    monkeypatch.delenv("IEHA_SCHEDULER", raising=False)
    assert isinstance(make_executor(workers=1), SerialExecutor)
    ex = make_executor(workers=2)
    try:
        assert isinstance(ex, ProcessExecutor) and ex.workers == 2
    finally:
        ex.close()


def test_results_keep_task_order():
    got = SerialExecutor().map(np.square, [3, 1, 2])
    assert got == [9, 1, 4]


def sleep_then_square(x):
    """A task that ends after 0.1 x seconds (the end order differs from the task order)."""
    import time

    time.sleep(0.1 * x)
    return x * x


def test_on_done_is_called_once_per_task_and_results_keep_task_order():
    tasks = [3, 0, 1]
    serial_seen = []
    got = SerialExecutor().map(sleep_then_square, tasks, on_done=lambda k, r: serial_seen.append((k, r)))
    assert got == [9, 0, 1] and serial_seen == [(0, 9), (1, 0), (2, 1)]
    pool, seen = ProcessExecutor(2), []
    try:
        got = pool.map(sleep_then_square, tasks, on_done=lambda k, r: seen.append((k, r)))
    finally:
        pool.close()
    assert got == [9, 0, 1]
    assert sorted(seen) == [(0, 9), (1, 0), (2, 1)]
