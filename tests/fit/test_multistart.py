"""Multi-start through an executor (identification/fit/stages.py `first_fit`,
identification/fit/tasks.py `StartTask`, issue 14 item 3): the same starts in this
process, through `SerialExecutor`, a pool of 2 spawned processes and a 2-worker Dask
`LocalCluster` on the loopback interface give the same fit.

Data: steady flow curves and one short valve step (10 ms at 10 kHz), so that the
workers compile a simulation too, but a small one.
"""

from __future__ import annotations

import numpy as np
import pytest

from ieha_jax import Params
from identification.fit import FIT_TOLERANCES, tasks
from identification.cli.worker import init_worker
from identification.data.csv_files import load_datasets
from identification.engine import DaskExecutor, ProcessExecutor, SerialExecutor, worker_cache
from identification.fit.stages import fit
from identification.data.synthetic import NOISE, add_noise, steady_columns, trace_columns, write_csv

TRUE = {"C_d": 0.66, "K_leak": 8e-14, "omega_c": 45.0, "F_C": 12.0, "b_v": 650.0, "b_e": 0.8}
DT = 1e-5
STARTS = 3
RTOL = 1e-10


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    params = Params().replace(**TRUE)
    n = 8
    t = np.arange(101) / 10_000.0
    columns = {"speed.csv": steady_columns(np.linspace(300, 5000, n), 10.0, 0.25, params),
               "pressure.csv": steady_columns(3000.0, np.linspace(0, 60, n), 0.13, params),
               "step.csv": trace_columns(t, np.where(t >= 0.002, 0.3, 0.0), 100.0 + 50.0 * t / t[-1], 3000.0,
                                         params, dt=DT)}
    rng = np.random.default_rng(7)
    d = tmp_path_factory.mktemp("multistart")
    return load_datasets([write_csv(d / k, add_noise(v, NOISE, rng), overwrite=True) for k, v in columns.items()])


def _fit(datasets, executor=None, on_iteration=None):
    return fit(datasets, starts=STARTS, seed=3, dt=DT, free=("K_leak", "omega_c", "C_d"),
               compile_cache=worker_cache(), executor=executor, on_iteration=on_iteration)


def _same(got, ref):
    assert got.cost == pytest.approx(ref.cost, rel=RTOL)
    np.testing.assert_allclose(got.u, ref.u, rtol=RTOL, atol=0)
    np.testing.assert_allclose(got.uncertainty.values, ref.uncertainty.values, rtol=RTOL, atol=0)
    assert [s.cost for s in got.starts] == pytest.approx([s.cost for s in ref.starts], rel=RTOL)
    assert [s.iterations for s in got.starts] == [s.iterations for s in ref.starts]
    assert [s.start for s in got.starts] == [s.start for s in ref.starts]
    for c in ref.sigma:
        assert got.sigma[c] == pytest.approx(ref.sigma[c], rel=RTOL)


@pytest.mark.slow
def test_starts_through_every_executor_equal_the_serial_fit(datasets):
    pytest.importorskip("distributed")
    from distributed import Client, LocalCluster

    ref_log, log = [], []
    ref = _fit(datasets, on_iteration=lambda k, info: ref_log.append((k, info.cost)))
    assert len(ref.starts) == STARTS and len({tuple(s.start.values()) for s in ref.starts}) == STARTS
    got = _fit(datasets, SerialExecutor(), on_iteration=lambda k, info: log.append((k, info.cost)))
    _same(got, ref)
    # Each start's iterations reach the callback afterwards, in start order, then the
    # noise rounds' as before: the same log as the serial fit's.
    assert [k for k, _ in log] == [k for k, _ in ref_log] and set(k for k, _ in log) == set(range(STARTS))
    np.testing.assert_allclose([c for _, c in log], [c for _, c in ref_log], rtol=RTOL)
    pool = ProcessExecutor(2, initializer=init_worker)
    try:
        _same(_fit(datasets, pool), ref)
    finally:
        pool.close()
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster) as client:
        dask = DaskExecutor(client, initializer=init_worker)
        try:
            _same(_fit(datasets, dask), ref)
        finally:
            dask.close()


def test_a_single_start_ignores_the_executor(datasets):
    """One start runs here: the executor is not asked (a single-start fit is unchanged)."""
    class Refusing(SerialExecutor):
        def map(self, fn, tasks):
            raise AssertionError("a single start went to the executor")

    res = fit(datasets, starts=1, dt=DT, free=("K_leak", "omega_c", "C_d"), compile_cache=worker_cache(),
              executor=Refusing())
    assert len(res.starts) == 1


def test_profiles_and_starts_share_one_problem_builder(datasets):
    """`FitSpec` rebuilds its problem through `ProblemSpec`: a start task's problem and a
    profile's are the same key, so a worker compiles the problem once for both."""
    res = fit(datasets, dt=DT, free=("K_leak", "omega_c", "C_d"), compile_cache=worker_cache())
    from identification.fit.setup import build_setup

    setup = build_setup(datasets, free=("K_leak", "omega_c", "C_d"), fixed=None, sigma=None, method="lm", dt=DT,
                        base=None, tol=FIT_TOLERANCES)
    task = tasks.start_tasks(setup, [setup.problem.start_coords()])[0]
    assert task.problem.token == tasks.FitSpec.of(res).token
    assert tasks.prepared(task.problem) is tasks.prepared(tasks.FitSpec.of(res))


@pytest.mark.slow  # 8-10 s: the fast tier stays under 3 min on the 2-core host
def test_cli_starts_on_two_workers_equal_the_serial_run(tmp_path):
    """``ieha fit --starts 3 --workers 2``: the starts run on the pool that the command
    builds for them (and closes), with the parameters and starts of ``--workers 1``."""
    import contextlib
    import io
    import json
    from pathlib import Path

    from identification.cli import main

    data = Path(__file__).resolve().parents[2] / "data"
    steady = [str(data / "flow_vs_speed.csv"), str(data / "flow_vs_pressure.csv")]
    docs, logs = [], []
    for workers in ("1", "2"):
        out, err = tmp_path / workers, io.StringIO()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            code = main(["fit", *steady, "--out", str(out), "--starts", "3", "--workers", workers])
        assert code == 0, err.getvalue()
        docs.append(json.loads((out / "params.json").read_text()))
        logs.append(err.getvalue())
    assert "3 starts on local processes (2 worker(s))" in logs[1] and "starts on" not in logs[0]
    serial, pool = docs
    for n in serial["free"]:
        assert pool["parameters"][n]["value"] == pytest.approx(serial["parameters"][n]["value"], rel=RTOL)
    assert [s["cost"] for s in pool["starts"]] == pytest.approx([s["cost"] for s in serial["starts"]], rel=RTOL)
    assert (tmp_path / "2" / "waterfall.png").exists()
