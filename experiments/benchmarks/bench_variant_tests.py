"""What the score tests of the mechanism variants add to a plain fit (issue 36, item 3:
at most 30 % of its wall time, compile included).

Each mode runs in a fresh process without any compilation cache (IEHA_CACHE_DIR=off, as a
first run on new files), alternated ``--rounds`` times (the machine is noisy), on a
variant-free set of `identification.data.variant_sets` (two steady curves, a step, a
sine-force trace, a slow sweep) written once, or on the CSV files of ``--files``:

* ``plain``: `identification.fit.fit` alone;
* ``after``: the fit, then `variant_tests`, their program compiled when they start;
* ``ahead``: what ``ieha fit`` runs: the fit with ``variant_tests_ahead`` (the tests'
  program compiled in a thread from the moment the fit's own program is lowered, while
  XLA compiles that), then `variant_tests` from the same cache.

The last column is (fit + tests) / the fastest plain fit.

Measured before (this 2-core host, 2026-12-23) with the tests' thread started with the fit
itself: 1.40x the plain fit on the design set, as running them after it (1.40x): the two
tracings then competed for the GIL, and the compile for a core with the fit's iterations.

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
MODES = ("plain", "after", "ahead")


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
    cache: dict = {}
    t0 = time.perf_counter()
    result = fit(datasets, compile_cache=cache, variant_tests_ahead=mode == "ahead")
    t1 = time.perf_counter()
    tests = variant_tests(result, compile_cache=cache) if mode != "plain" else ()
    t2 = time.perf_counter()
    print(f"{t1 - t0:.2f} {t2 - t1:.2f} {len(tests)}")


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
            out = subprocess.run([sys.executable, __file__, "--child", folder, mode], capture_output=True,
                                 text=True, env=env, cwd=REPO, check=True).stdout.split()
            f, t = float(out[0]), float(out[1])
            times[mode].append((f, t))
            print(f"round {k + 1} {mode}: fit {f:.1f} s, tests {t:.1f} s", flush=True)
    plain = min(f for f, _ in times["plain"])
    print("\n| mode | fit [s] | tests [s] | (fit + tests) / plain fit |")
    print("|---|---|---|---|")
    for mode in MODES:
        f, t = min(times[mode], key=lambda ft: ft[0] + ft[1])
        print(f"| {mode} | {f:.1f} | {t:.1f} | {(f + t) / plain:.2f} |")
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--child":
        child(sys.argv[2], sys.argv[3])
        sys.exit(0)
    sys.exit(main())
