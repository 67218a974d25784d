"""Where a cold fit's compile goes (issue 15): the residual-and-Jacobian program of the
latency benchmark's four files (`bench_fit.latency_files`: a steady curve, open loop at
5 kHz and 10 kHz, closed loop at 2 kHz) traced and lowered, XLA-compiled, and run, for
the previous code (``--previous``, by default the main branch before issue 15, from
``git archive``) and this tree, each in fresh processes run from its own source folder
without any compilation cache, alternated ``--rounds`` times (the machine is noisy).

    python experiments/benchmarks/bench_compile.py [--rounds N] [--previous REV]
"""

from __future__ import annotations

import argparse
import glob
import os
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.abspath(os.path.join(HERE, "..", ".."))


def child(folder: str) -> None:
    """In a fresh process (PYTHONPATH picks the source): the fit program of the files in
    folder, timed by stage; prints one line of seconds."""
    import time

    import ieha_jax.runtime

    ieha_jax.runtime.use_compiled_loops()
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from identification.data.csv_files import load_datasets
    from identification.data.experiments import make_experiment
    from identification.fit.objective import FitProblem
    from identification.fit.optimize import make_residual_functions

    experiments = [make_experiment(d) for d in load_datasets(sorted(glob.glob(os.path.join(folder, "*.csv"))))]
    problem = FitProblem.build(experiments, ("C_d", "K_leak", "omega_c", "F_C", "b_v", "b_e"))
    _, res_jac = make_residual_functions(problem.residuals)
    args = (jnp.asarray(problem.start_coords()), jnp.ones(len(problem.channels)), problem.measured_data())
    t0 = time.perf_counter()
    lowered = res_jac.lower(*args)
    t1 = time.perf_counter()
    program = lowered.compile()
    t2 = time.perf_counter()
    jax.block_until_ready(program(*args))
    t3 = time.perf_counter()
    for _ in range(3):
        jax.block_until_ready(program(*args))
    t4 = time.perf_counter()
    print(f"STAGES {t1 - t0:.3f} {t2 - t1:.3f} {(t4 - t3) / 3:.4f} {t3 - t2:.4f}")


def main(argv=None) -> None:
    sys.path.insert(0, HERE)
    from bench_fit import PREVIOUS, latency_files

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--previous", default=PREVIOUS)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(args.child)
        return
    tmp = tempfile.mkdtemp(prefix="ieha-compile-")
    prev_root = os.path.join(tmp, "previous")
    os.makedirs(prev_root)
    archive = subprocess.run(["git", "archive", args.previous, "identification", "ieha_jax"], cwd=REPO,
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", prev_root], input=archive, check=True)
    files = os.path.dirname(latency_files(os.path.join(tmp, "files"), 1)[0])
    print(f"== compile stages of the four files' fit program: previous = {args.previous}, new = this tree ==")
    print("| round | code | trace + lower | XLA compile | one run (r, J) |")
    print("|---|---|---|---|---|")
    for k in range(args.rounds):
        for label, root in (("previous", prev_root), ("new", REPO)):
            env = dict(os.environ, PYTHONPATH=root, IEHA_CACHE_DIR="off")
            out = subprocess.run([sys.executable, os.path.abspath(__file__), "--child", files], env=env, cwd=root,
                                 capture_output=True, text=True)
            if out.returncode != 0:
                raise RuntimeError(f"{label} failed:\n{out.stderr[-2000:]}")
            trace, comp, run, _ = (float(v) for v in out.stdout.split("STAGES")[-1].split())
            print(f"| {k + 1} | {label} | {trace:.2f} s | {comp:.2f} s | {run:.3f} s |", flush=True)


if __name__ == "__main__":
    main()
