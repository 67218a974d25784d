"""Fit benchmark (issue 3, item 8): `ieha fit` of data/ against two comparators, one run;
and (issue 14) the profile likelihood of all six parameters on three engines.

    python experiments/benchmarks/bench_fit.py [--radau-iterations N]
        [--section all|fit|profile|latency|realistic] [--workers N] [--previous REV]

All three minimise the same objective: the weighted residuals of data/*.csv with the
noise levels that ieha-jax estimated (held fixed for the comparison), over the six
unknowns in the same fitted coordinates, from the nominal start.

* ieha-jax: Levenberg-Marquardt with exact Jacobians through the jitted simulation
  (dt = FIT_DT); compile time shown apart.
* (a) what a user without this tool writes: `scipy.optimize.least_squares` with
  finite-difference Jacobians, driving the numpy model (tests/reference_numpy.py)
  solved by `solve_ivp(method="Radau", rtol=1e-7)`. It is far too slow to finish, so
  it runs N Jacobian evaluations (default 1) and its time per residual evaluation is
  extrapolated to the number of residual evaluations that (b), the same algorithm on
  the same objective, needed; this is printed as an extrapolation.
* (b) the same finite-difference least squares on our own jitted forward model, to
  isolate what exact Jacobians buy; it is compared with ieha-jax's LM on the same
  objective (noise levels fixed, so no noise-estimation rounds), compile times apart.

Section "profile" (issue 14): `uncertainty.profile.profile_fit` of all six parameters of the fit of
data/ (12 chains, each a task), serial in this process vs a local pool of spawned
processes vs a Dask LocalCluster (loopback), N workers each, twice on each engine: "cold"
includes starting the workers and each worker's imports and compile (loaded from the
persistent compile cache where another process wrote it), "warm" is the same engine again
with every worker holding its compiled program. The speed-up is against the serial run of
the same kind, and the intervals must agree with the serial ones.

Section "realistic" (issue 24): the remedied fit of data/realistic (``--offsets p_bar,e_mm
--loss huber --initial-state fit``) by the code before issue 24 (three competing
initial-state starts) and by this tree (the multiple-shooting first fit), side by side in
one run, wall and CPU seconds, and how far their parameters differ.

Section "phase" (issue 35): the plain fit of data/ (the shaft angles fitted, their scan's
8 evaluations from the residual-only program) beside ``--phase zero``, in this process
with its programs compiled (best of 3 each): the fit's own seconds (`FitResult.fit_s`) and
the scan's.

Section "latency" (issue 15): the previous approach (the source at ``--previous``, by
default the main branch before issue 15, extracted with ``git archive``) and this tree,
side by side in one run, each in fresh processes with its own fresh compilation cache:
``ieha fit`` start to finish on four synthetic files of the issue's kinds (a steady curve,
open-loop traces at 5 kHz and 10 kHz, a closed-loop trace at 2 kHz), cold cache; then on
four other files of the same kinds and lengths (other input signals, other noise) with
that cache warm; the time to write report.md with all plots of a fit of data/; and
``ieha fit data/*.csv`` start to finish with a cold cache of its own.
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import time

import ieha_jax.runtime

ieha_jax.runtime.use_compiled_loops()  # before JAX's first computation (ieha_jax.runtime)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "tests"))
from reference_numpy import NumpyIEHA  # noqa: E402

from identification.data.csv_files import load_datasets
from identification.fit.stages import fit
from identification.fit.optimize import bind_data, make_residual_functions


def numpy_residuals(problem, datasets, sigma, rtol):
    """The same residual vector with the numpy model and Radau."""
    chans = {c: sigma[c] for c in problem.channels}
    counter = {"sims": 0, "calls": 0}

    def fun(u):
        counter["calls"] += 1
        vals = {n: float(problem.transforms[n].to_value(u[i])) for i, n in enumerate(problem.free)}
        base = {k: float(v) for k, v in problem.base.as_dict().items()}
        p = {**base, **vals}
        parts = []
        for d in datasets:
            if d.kind == "steady":
                w = d.speed
                eta = np.where(w**2 + p["omega_c"] ** 2 > 0, w**2 / (w**2 + p["omega_c"] ** 2), 0.0)
                q = 2 * p["N_p"] * p["S_p"] * w / (2 * np.pi) * d.eccentricity * eta - p["K_leak"] * d.pressure
                parts.append((q - d.flow) / chans["flow_lpm"])
                continue
            m = NumpyIEHA(p, X=lambda tt, d=d: np.interp(tt, d.t, d.X), F_c=lambda tt, d=d: np.interp(tt, d.t, d.F_c),
                          omega=lambda tt, d=d: np.interp(tt, d.t, d.omega),
                          theta=lambda tt, d=d: np.interp(tt, d.t, np.concatenate(
                              [[0.0], np.cumsum(0.5 * (d.omega[1:] + d.omega[:-1]) * np.diff(d.t))])))
            sol = m.solve(np.asarray(d.t), rtol=rtol, atol_scale=rtol)
            counter["sims"] += 1
            state = {"e_mm": sol.y[0], "y_mm": sol.y[3], "p_bar": sol.y[5]}
            for c in ("y_mm", "p_bar", "e_mm"):
                if c in d.measured:
                    parts.append((state[c] - d.measured[c]) / chans[c])
        return np.concatenate(parts)

    return fun, counter


def profile_section(datasets, res, workers: int) -> None:
    """Issue 14: the profiles of every free parameter, serial vs pool vs LocalCluster."""
    from identification.cli.worker import init_worker
    from identification.engine import DaskExecutor, ProcessExecutor, SerialExecutor
    from identification.uncertainty.profile import profile_fit

    def dask_executor():
        """The executor and what closes it: the bench owns the cluster and its client."""
        from distributed import Client, LocalCluster

        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None)
        client = Client(cluster)
        return DaskExecutor(client, initializer=init_worker), lambda: (client.close(), cluster.close())

    def pool():
        ex = ProcessExecutor(workers, init_worker)
        return ex, ex.close

    engines = [("serial (this process)", lambda: (SerialExecutor(), lambda: None)),
               (f"local pool, {workers} spawned processes", pool),
               (f"Dask LocalCluster, {workers} workers (loopback)", dask_executor)]
    rows, reference = [], None
    for label, make in engines:
        print(f"== profile of {', '.join(res.problem.free)}: {label} ==", flush=True)
        t0 = time.perf_counter()
        ex, close = make()
        t_start = time.perf_counter() - t0
        for run in ("cold", "warm"):
            # cold: the workers import, compile (persistent cache) and walk; warm: the
            # same engine again, every worker holding its compiled program.
            t1 = time.perf_counter()
            profiles = profile_fit(res, executor=ex, progress=lambda s: print("  " + s, flush=True))
            wall = time.perf_counter() - t1 + (t_start if run == "cold" else 0.0)
            ends = {n: p.ci_coords for n, p in profiles.items()}
            reference = reference or ends
            same = all(np.allclose(np.array(ends[n], float), np.array(reference[n], float), rtol=1e-9, atol=0,
                                   equal_nan=True) for n in ends)
            fits = sum(p.fits for p in profiles.values())
            rows.append((label, run, wall, fits, same))
            print(f"  {run}: {wall:.1f} s, {fits} profile fits", flush=True)
        close()
    print()
    print("| engine | run | wall time | profile fits | speed-up vs serial (same run) | intervals equal serial |")
    print("|---|---|---|---|---|---|")
    serial = {run: wall for label, run, wall, *_ in rows[:2]}
    for label, run, wall, fits, same in rows:
        print(f"| {label} | {run} | {wall:.1f} s | {fits} | {serial[run] / wall:.2f}x | {'yes' if same else 'NO'} |")


PREVIOUS = "d01de82"
"""main before issue 15 (inputs as constants of the program, constrained-layout plots)."""
REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


def latency_files(folder, seed: int) -> list[str]:
    """The issue's four kinds of file, made with identification.data.synthetic: a steady curve,
    open-loop traces at 5 kHz and 10 kHz, a closed-loop trace at 2 kHz. Other seeds give
    other input signals (step times, amplitudes, periods) and other noise, the same lengths."""
    from identification.data.synthetic import (NOISE, TRUE_VALUES, add_noise, sample_times, steady_columns,
                                               trace_columns, write_csv)
    from ieha_jax import Params

    params = Params().replace(**TRUE_VALUES)
    rng = np.random.default_rng(seed)
    shift = 0.1 * (seed % 5)
    t5, t10, t2 = sample_times(0.05, 5_000.0), sample_times(0.1, 10_000.0), sample_times(0.1, 2_000.0)
    cols = {
        "steady.csv": steady_columns(np.linspace(300, 5000, 14) * (1 + shift), 10.0, 0.25, params),
        "step_5khz.csv": trace_columns(t5, np.where(t5 >= 0.005 + 0.01 * shift, 0.3 - shift, 0.0), 100.0,
                                       3000.0, params),
        "sine_10khz.csv": trace_columns(t10, 0.5 * np.sin(2 * np.pi * t10 / (0.05 + 0.02 * shift)),
                                        300.0 * np.sin(2 * np.pi * t10 / 0.1), 3000.0, params),
        "closed_2khz.csv": trace_columns(t2, np.where(t2 >= 0.01 + 0.02 * shift, 1.0 + shift, 0.0), 50.0,
                                         3000.0, params, closed_loop=True),
    }
    os.makedirs(folder, exist_ok=True)
    return [str(write_csv(os.path.join(folder, n), add_noise(c, NOISE, rng), overwrite=True))
            for n, c in cols.items()]


def _run(root: str, args: list[str], cache: str, extra_env: dict | None = None) -> tuple[float, str]:
    """(wall time, output) of ``python ARGS`` in a fresh process on the source at root."""
    import subprocess

    env = dict(os.environ, PYTHONPATH=root, IEHA_CACHE_DIR=cache, **(extra_env or {}))
    t0 = time.perf_counter()
    # cwd = root: ``python -m`` puts the working directory before PYTHONPATH on sys.path, so
    # run from the repository it would import this tree's code for the previous one too
    # (it did, until this was found: the earlier "previous" columns measured this tree).
    out = subprocess.run([sys.executable, *args], env=env, cwd=root, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(f"{args} failed on {root}:\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}")
    return wall, out.stdout


def _timed_fit(root: str, files: list[str], out: str, cache: str) -> dict:
    """``ieha fit`` start to finish; its params.json's compile and fit times."""
    import json

    wall, _ = _run(root, ["-m", "identification.cli.main", "fit", *files, "--out", out, "--overwrite"], cache)
    with open(os.path.join(out, "params.json")) as f:
        timings = json.load(f)["timings"]
    return {"wall": wall, "compile": timings["compile_s"], "fit": timings["fit_s"]}


def report_child() -> None:
    """In a fresh process (the caller's PYTHONPATH picks the source): fit data/, then time
    report.md with all its plots (params.json apart); prints the seconds.

    The environment variable IEHA_REPORT_FILES (a glob) fits other files instead, e.g. a long
    recording, and IEHA_REPORT_LOSS picks the loss (default l2; huber marks down-weighted
    samples in the residual plots); IEHA_REPORT_WARM_UP=1 first imports matplotlib and draws
    a tiny figure, as ``ieha fit`` does during the fit (`report.common.warm_up_plotting`)."""
    import tempfile

    from identification import report

    files = sorted(glob.glob(os.environ.get("IEHA_REPORT_FILES") or os.path.join(REPO, "data", "*.csv")))
    res = fit(load_datasets(files), loss=os.environ.get("IEHA_REPORT_LOSS", "l2"))
    with tempfile.TemporaryDirectory() as out:
        from pathlib import Path

        out = Path(out)
        _, doc = report.write_params(res, out, fixed={}, command=["bench"])
        if os.environ.get("IEHA_REPORT_WARM_UP"):
            # what `ieha fit` does in a background thread while the fit computes
            report.common.warm_up_plotting()
        t0, c0 = time.perf_counter(), time.process_time()
        report.write_report(res, out, doc)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        # CPU seconds first (a shared machine's load inflates the wall time), REPORT_S last (parsed)
        print(f"REPORT_CPU_S {cpu:.3f}")
        print(f"REPORT_S {wall:.3f}")


def previous_tree(previous: str, prefix: str) -> tuple[str, str]:
    """A fresh temporary directory, and in it (``previous/``) the packages of commit
    ``previous`` extracted with ``git archive``: the comparator of a side-by-side run."""
    import subprocess
    import tempfile

    tmp = tempfile.mkdtemp(prefix=prefix)
    prev_root = os.path.join(tmp, "previous")
    os.makedirs(prev_root)
    archive = subprocess.run(["git", "archive", previous, "identification", "ieha_jax"], cwd=REPO,
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", prev_root], input=archive, check=True)
    return tmp, prev_root


def latency_section(previous: str) -> None:
    """Issue 15: the previous approach and this tree, side by side (ratios from one run)."""
    tmp, prev_root = previous_tree(previous, "ieha-latency-")
    print(f"== latency (issue 15): previous = {previous} (in {prev_root}), new = this tree ==", flush=True)
    set_a = latency_files(os.path.join(tmp, "files_a"), 1)
    set_b = latency_files(os.path.join(tmp, "files_b"), 2)
    rows = {}
    for label, root in (("previous", prev_root), ("new", REPO)):
        _, where = _run(root, ["-c", "import identification, ieha_jax; print(identification.__file__, "
                                     "ieha_jax.__file__)"], os.path.join(tmp, "cache_check"))
        if not all(os.path.abspath(w).startswith(os.path.abspath(root) + os.sep) for w in where.split()):
            raise RuntimeError(f"the {label} run would import {where.strip()}, not the source in {root}")
        cache = os.path.join(tmp, f"cache_{label}")
        cold = _timed_fit(root, set_a, os.path.join(tmp, f"out_{label}_a"), cache)
        print(f"  {label}, cold cache: {cold}", flush=True)
        warm = _timed_fit(root, set_b, os.path.join(tmp, f"out_{label}_b"), cache)
        print(f"  {label}, warm cache, other files: {warm}", flush=True)
        data_cold = _timed_fit(root, sorted(glob.glob(os.path.join(REPO, "data", "*.csv"))),
                               os.path.join(tmp, f"out_{label}_data"), os.path.join(tmp, f"cache_{label}_data"))
        print(f"  {label}, data/*.csv, cold cache: {data_cold}", flush=True)
        _, out = _run(root, [os.path.abspath(__file__), "--section", "report-child"], cache)
        report_s = float(out.split("REPORT_S")[-1])
        print(f"  {label}, report.md + plots of data/: {report_s:.2f} s", flush=True)
        warmed_s = None
        if os.path.isfile(os.path.join(root, "identification", "report", "common.py")) and "warm_up_plotting" in open(
                os.path.join(root, "identification", "report", "common.py")).read():
            _, out = _run(root, [os.path.abspath(__file__), "--section", "report-child"], cache,
                          extra_env={"IEHA_REPORT_WARM_UP": "1"})
            warmed_s = float(out.split("REPORT_S")[-1])
            print(f"  {label}, report.md + plots of data/ after ieha fit's warm-up: {warmed_s:.2f} s", flush=True)
        rows[label] = (cold, warm, report_s, data_cold, warmed_s)
    print()
    print("| | previous | new | target |")
    print("|---|---|---|---|")
    for label, get, target in (
            ("cold: `ieha fit` start to finish", lambda r: f"{r[0]['wall']:.1f} s", ""),
            ("cold: fit compute (timings.fit_s)", lambda r: f"{r[0]['fit']:.1f} s", ""),
            ("cold: compile", lambda r: f"{r[0]['compile']:.1f} s", ""),
            ("cold: wall beyond the fit's compute / that compute",
             lambda r: f"{(r[0]['wall'] - r[0]['fit']) / r[0]['fit']:.2f}x", "<= 1.0x"),
            ("warm, other files: `ieha fit` start to finish", lambda r: f"{r[1]['wall']:.1f} s", ""),
            ("warm, other files: compile / cold compile", lambda r: f"{r[1]['compile'] / r[0]['compile']:.2f}x "
             f"({r[1]['compile']:.1f} s)", "<= 0.2x"),
            ("report.md with all plots, data/ (fresh process, matplotlib's import included)",
             lambda r: f"{r[2]:.2f} s", "<= 2 s"),
            ("the same after the import and first figure that `ieha fit` does during the fit",
             lambda r: "-" if r[4] is None else f"{r[4]:.2f} s", "<= 2 s"),
            ("`ieha fit data/*.csv`, cold cache, start to finish", lambda r: f"{r[3]['wall']:.1f} s "
             f"(compile {r[3]['compile']:.1f} s, fit {r[3]['fit']:.1f} s)", "")):
        print(f"| {label} | {get(rows['previous'])} | {get(rows['new'])} | {target} |")


REALISTIC_PREVIOUS = "6eade8e"
"""The tree before issue 24: three competing initial-state starts, staged entry, horizons."""


def _cpu_of(run):
    """(result of run(), CPU seconds of the child processes it waited for)."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = run()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return out, (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)


def realistic_section(previous: str) -> None:
    """Issue 24: the remedied fit of data/realistic (offsets, Huber, fitted initial states),
    the previous approach (``previous``, extracted with ``git archive``) and this tree, each
    in fresh processes with a fresh compilation cache: a cold run, then (this tree) a warm
    one. CPU seconds beside the wall time: the shared machine's load inflates the wall."""
    import json

    tmp, prev_root = previous_tree(previous, "ieha-realistic-")
    files = sorted(glob.glob(os.path.join(REPO, "data", "realistic", "*.csv")))
    flags = ["--offsets", "p_bar,e_mm", "--loss", "huber", "--initial-state", "fit"]
    print(f"== data/realistic, remedied fit (issue 24): previous = {previous}, new = this tree ==", flush=True)
    rows = []
    for label, root, runs in (("previous", prev_root, ("cold",)), ("new", REPO, ("cold", "warm"))):
        cache = os.path.join(tmp, f"cache_{label}")
        for kind in runs:
            out = os.path.join(tmp, f"out_{label}_{kind}")
            (wall, _), cpu = _cpu_of(lambda: _run(root, ["-m", "identification.cli.main", "fit", *files, "--out",
                                                         out, "--overwrite", *flags], cache))
            with open(os.path.join(out, "params.json")) as f:
                doc = json.load(f)
            values = {n: p["value"] for n, p in doc["parameters"].items()}
            rows.append((label, kind, wall, cpu, doc["timings"]["compile_s"], doc["timings"]["fit_s"],
                         doc.get("cost"), values))
            print(f"  {label}, {kind}: wall {wall:.1f} s, CPU {cpu:.1f} s, {doc['timings']}", flush=True)
    ref = rows[0][7]
    print()
    print("| code | cache | wall [s] | CPU [s] | compile [s] | fit [s] | cost | max rel. difference to previous |")
    print("|---|---|---|---|---|---|---|---|")
    for label, kind, wall, cpu, comp, fit_s, cost, values in rows:
        diff = max(abs(values[n] / ref[n] - 1.0) for n in ref if ref[n])
        print(f"| {label} | {kind} | {wall:.1f} | {cpu:.1f} | {comp:.1f} | {fit_s:.1f} | {cost} | {diff:.2e} |")


def phase_section(datasets, repeats: int = 3) -> None:
    """Issue 35: seconds fitting data/ with the shaft angles fitted and with --phase zero."""
    from identification.fit import phase_scan

    scanned = phase_scan.scanned_start
    spent: list[float] = []

    def timed(*args):
        t0 = time.perf_counter()
        out = scanned(*args)
        spent.append(time.perf_counter() - t0)
        return out

    phase_scan.scanned_start = timed
    cache: dict = {}
    rows = []
    try:
        for phase in ("fit", "zero"):
            fit(datasets, phase=phase, compile_cache=cache, variant_tests_ahead=True)  # compiles
            runs = []
            for _ in range(repeats):
                spent.clear()
                res = fit(datasets, phase=phase, compile_cache=cache, variant_tests_ahead=True)
                runs.append((res.fit_s, sum(spent), res.n_jacobians))
            rows.append((phase, min(runs)))
    finally:
        phase_scan.scanned_start = scanned
    print("| data/ | fitting (best of 3) | of it, the angle scan | Jacobians |")
    print("|---|---|---|---|")
    for phase, (fit_s, scan_s, n_jac) in rows:
        print(f"| --phase {phase} | {fit_s:.2f} s | {scan_s:.2f} s | {n_jac} |")
    print(f"ratio fitted / zero: {rows[0][1][0] / rows[1][1][0]:.2f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radau-iterations", type=int, default=1,
                    help="Jacobian evaluations that comparator (a) is allowed before extrapolating")
    ap.add_argument("--section", choices=("all", "fit", "profile", "latency", "report-child", "realistic", "phase"),
                    default="all",
                    help="fit: the comparators; profile: the profile engines (issue 14); all: both; "
                         "latency: issue 15's latencies, previous vs new (report-child: its helper)")
    ap.add_argument("--previous", default=PREVIOUS, help="git revision of the previous approach (latency)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                    help="workers of the pool and the LocalCluster (default: one per core)")
    args = ap.parse_args(argv)
    if args.section == "realistic":
        realistic_section(REALISTIC_PREVIOUS)
        return
    if args.section == "latency":
        latency_section(args.previous)
        return
    if args.section == "report-child":
        report_child()
        return
    files = sorted(glob.glob(os.path.join(os.path.dirname(__file__), "..", "..", "data", "*.csv")))
    datasets = load_datasets(files)
    if args.section == "phase":
        phase_section(datasets)
        return
    if args.section == "profile":
        res = fit(datasets, progress=lambda s: print("  " + s, flush=True))
        profile_section(datasets, res, args.workers)
        return

    print("== ieha-jax: ieha fit data/*.csv (LM, exact Jacobians) ==", flush=True)
    cache: dict = {}
    t0 = time.perf_counter()
    res = fit(datasets, progress=lambda s: print("  " + s, flush=True), compile_cache=cache)
    total = time.perf_counter() - t0
    print(f"  total {total:.1f} s = compile {res.compile_s:.1f} s + fit {res.fit_s:.1f} s; "
          f"{res.iterations} iterations, {res.n_simulations} simulations ({res.n_jacobians} with the "
          f"Jacobian); cost {res.cost:.6g}", flush=True)
    problem = res.problem
    sigma = res.sigma
    s_vec = jnp.asarray([sigma[c] for c in problem.channels])
    u0 = problem.coords_of({})

    print("== ieha-jax LM on the comparators' objective (noise levels fixed, compiled above) ==", flush=True)
    t0 = time.perf_counter()
    res_fixed = fit(datasets, sigma=sigma, compile_cache=cache)
    time_fixed = time.perf_counter() - t0
    print(f"  {time_fixed:.1f} s, {res_fixed.iterations} iterations, {res_fixed.n_simulations} simulations "
          f"({res_fixed.n_jacobians} with the Jacobian); cost {res_fixed.cost:.6g}", flush=True)

    print("== (b) scipy least_squares, finite-difference Jacobian, our jitted model ==", flush=True)
    res_fn, _ = make_residual_functions(problem.residuals)
    data = problem.measured_data()
    t0 = time.perf_counter()
    f_b = bind_data(res_fn.lower(jnp.asarray(u0), s_vec, data).compile(), data)
    compile_b = time.perf_counter() - t0
    count_b = {"n": 0}

    def fun_b(u):
        count_b["n"] += 1
        return np.asarray(f_b(jnp.asarray(u), s_vec))

    t0 = time.perf_counter()
    out_b = least_squares(fun_b, u0, method="trf", x_scale="jac", xtol=1e-10, ftol=1e-12, gtol=1e-10,
                          max_nfev=200)
    time_b = time.perf_counter() - t0
    cost_b = 0.5 * float(out_b.fun @ out_b.fun)
    print(f"  {time_b:.1f} s, {out_b.nfev} iterations (function evaluations {out_b.nfev}, "
          f"Jacobians {out_b.njev}), simulations {count_b['n']}, cost {cost_b:.6g}, status {out_b.status}",
          flush=True)

    print("== (a) scipy least_squares, finite differences, numpy model + Radau (rtol 1e-7) ==", flush=True)
    fun_a, counter_a = numpy_residuals(problem, datasets, sigma, 1e-7)
    t0 = time.perf_counter()
    out_a = least_squares(fun_a, u0, method="trf", x_scale="jac", max_nfev=args.radau_iterations)
    time_a = time.perf_counter() - t0
    # (a) is (b)'s algorithm on the same objective with a slower residual function, so it
    # would need (b)'s number of residual evaluations: extrapolate with that count.
    per_eval_a = time_a / max(counter_a["calls"], 1)
    extrap_a = per_eval_a * count_b["n"]
    cost_a = 0.5 * float(out_a.fun @ out_a.fun)
    print(f"  ran {out_a.njev} Jacobian evaluation(s) in {time_a:.1f} s ({counter_a['calls']} residual "
          f"evaluations, {counter_a['sims']} Radau simulations of the transients); cost after them "
          f"{cost_a:.6g}; EXTRAPOLATED to the {count_b['n']} residual evaluations (b) needed: "
          f"{extrap_a:.0f} s", flush=True)

    print()
    print("| method | wall time | iterations | simulations | final cost | ieha-jax faster by |")
    print("|---|---|---|---|---|---|")
    print(f"| `ieha fit` (whole job: compile, LM, noise estimation, uncertainty) | {total:.1f} s (compile "
          f"{res.compile_s:.1f} s) | {res.iterations} | {res.n_simulations} ({res.n_jacobians} with Jacobian) | "
          f"{res.cost:.6g} | - |")
    print(f"| ieha-jax LM, exact Jacobian, noise fixed | {time_fixed:.1f} s (+ compile {res.compile_s:.1f} s) | "
          f"{res_fixed.iterations} | {res_fixed.n_simulations} ({res_fixed.n_jacobians} with Jacobian) | "
          f"{res_fixed.cost:.6g} | - |")
    print(f"| (b) scipy LSQ + FD on our jitted model, noise fixed | {time_b:.1f} s (+ compile {compile_b:.1f} s) | "
          f"{out_b.njev} Jacobians | {count_b['n']} | {cost_b:.6g} | {time_b / time_fixed:.1f}x "
          f"(with compile: {(time_b + compile_b) / (time_fixed + res.compile_s):.1f}x) |")
    print(f"| (a) scipy LSQ + FD + numpy/Radau | {extrap_a:.0f} s EXTRAPOLATED ({time_a:.0f} s for {out_a.njev} "
          f"iteration(s)) | {out_b.njev} Jacobians assumed, as (b) | {count_b['n']} residual evaluations assumed "
          f"({counter_a['calls']} run) | {cost_a:.6g} (not converged) | "
          f"{extrap_a / total:.0f}x the whole job, {extrap_a / (time_fixed + res.compile_s):.0f}x the LM "
          f"with compile |")
    if args.section == "all":
        print()
        profile_section(datasets, res, args.workers)


if __name__ == "__main__":
    main()
