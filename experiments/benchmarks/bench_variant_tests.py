"""What the score tests of the mechanism variants add to a plain fit (issue 36, item 3:
at most 30 % of its wall time, compile included).

Each mode runs in a fresh process without any compilation cache (IEHA_CACHE_DIR=off, as a
first run on new files), alternated ``--rounds`` times (the machine is noisy), on a
variant-free set of `identification.data.variant_sets` (two steady curves, a step, a
sine-force trace, a slow sweep) written once:

* ``plain``: `identification.fit.fit` alone;
* ``tests``: the fit, then `variant_tests` (as ``ieha fit`` runs them);
* ``cli``: ``ieha fit FILES`` itself; its wall time with the tests' seconds (its "score
  tests ... in X s" line) taken out is the plain command's.

Measured once (this 2-core host, 2026-12-23) with a third mode that compiled the tests'
program in a thread while the fit ran: 1.40x the plain fit, as running them after it
(1.40x), since the fit's XLA loop then lost a core; it was removed.

    PYTHONPATH=. python experiments/benchmarks/bench_variant_tests.py [--rounds 2] [--files DIR]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.abspath(os.path.join(HERE, "..", ".."))
MODES = ("plain", "tests", "cli")


def child(folder: str, mode: str) -> None:
    import glob
    import time

    import ieha_jax.runtime

    ieha_jax.runtime.use_compiled_loops()
    import jax

    jax.config.update("jax_enable_x64", True)
    from identification.data import load_datasets
    from identification.fit import fit
    from identification.uncertainty.variant_tests import variant_tests

    datasets = load_datasets(sorted(glob.glob(os.path.join(folder, "*.csv"))))
    t0 = time.perf_counter()
    result = fit(datasets)
    t1 = time.perf_counter()
    tests = variant_tests(result) if mode == "tests" else ()
    t2 = time.perf_counter()
    print(f"{t1 - t0:.2f} {t2 - t1:.2f} {len(tests)}")


def cli_run(folder: str, env: dict) -> tuple[float, float]:
    """(wall time of ``ieha fit`` without its score tests, the tests' seconds)."""
    import glob
    import re
    import time

    out = tempfile.mkdtemp(prefix="bench_variant_tests_out_")
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-m", "identification.cli.main", "fit",
                          *sorted(glob.glob(os.path.join(folder, "*.csv"))), "--out", os.path.join(out, "fit")],
                         capture_output=True, text=True, env=env, cwd=REPO, check=True)
    wall = time.perf_counter() - t0
    tests = float(re.search(r"score tests of .* in ([0-9.]+) s", run.stderr).group(1))
    return wall - tests, tests


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--files", default=None, help="a folder of CSV files (default: a variant-free set, written)")
    args = ap.parse_args(argv)
    folder = args.files
    if folder is None:
        folder = tempfile.mkdtemp(prefix="bench_variant_tests_")
        subprocess.run([sys.executable, "-c", (
            "import jax; jax.config.update('jax_enable_x64', True)\n"
            "from identification.data.variant_sets import variant_truth, write_variant_set\n"
            f"write_variant_set({folder!r}, variant_truth(()), 1)")], check=True, cwd=REPO,
            env={**os.environ, "PYTHONPATH": REPO})
    env = {**os.environ, "PYTHONPATH": REPO, "IEHA_CACHE_DIR": "off"}
    times: dict[str, list[tuple[float, float]]] = {m: [] for m in MODES}
    for k in range(args.rounds):
        for mode in MODES:
            if mode == "cli":
                f, t = cli_run(folder, env)
            else:
                out = subprocess.run([sys.executable, __file__, "--child", folder, mode], capture_output=True,
                                     text=True, env=env, cwd=REPO, check=True).stdout.split()
                f, t = float(out[0]), float(out[1])
            times[mode].append((f, t))
            print(f"round {k + 1} {mode}: fit {f:.1f} s, tests {t:.1f} s", flush=True)
    plain = min(f for f, _ in times["plain"])
    print("\n| mode | fit (cli: the command less the tests) [s] | tests [s] | tests over the plain fit |")
    print("|---|---|---|---|")
    for mode in MODES:
        f, t = min(times[mode], key=lambda ft: ft[0] + ft[1])
        base = f if mode == "cli" else plain
        print(f"| {mode} | {f:.1f} | {t:.1f} | {t / base:.2f} |")
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--child":
        child(sys.argv[2], sys.argv[3])
        sys.exit(0)
    sys.exit(main())
