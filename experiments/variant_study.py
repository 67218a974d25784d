"""Issue 36: how often does a plain fit name a mechanism variant that is not there, and
does it name the ones that are?

Noise draws of the variant sets (`identification.data.variant_sets`: two steady curves,
data/'s step and sine-force trace, a slow sweep through zero velocity), from a truth with
the variants of ``--truth`` (default none), each fitted as ``ieha fit FILES`` would (the
shaft angles fitted) and score-tested (`uncertainty.variant_tests`). Counts, per
variant, the draws in which it was called significant (p < 0.001 / 3).

    PYTHONPATH=. python experiments/variant_study.py --draws 50 --out results/variants.json
    PYTHONPATH=. python experiments/variant_study.py --truth stribeck,turbulent_leak --draws 5

The result file is never overwritten (a new name is chosen). Prints the table of
docs/model-structure.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import ieha_jax.runtime  # noqa: E402

ieha_jax.runtime.use_compiled_loops()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from ieha_jax import MECHANISMS  # noqa: E402
from identification.data import load_datasets  # noqa: E402
from identification.data.synthetic import write_csv  # noqa: E402
from identification.data.variant_sets import noise_free_columns, variant_set, variant_truth  # noqa: E402
from identification.fit import fit  # noqa: E402
from identification.uncertainty.variant_tests import variant_tests  # noqa: E402
from stress_suite import new_name  # noqa: E402 (experiments/ is the script's own folder on sys.path)


def one_draw(truth, seed: int, clean, cache: dict) -> dict:
    """Fit one noise draw and score-test it: {variant: p-value}, the time, the tests' time."""
    with tempfile.TemporaryDirectory() as tmp:
        paths = [write_csv(Path(tmp) / name, cols) for name, cols in variant_set(truth, seed, clean=clean).items()]
        datasets = load_datasets(paths)
    t0 = time.perf_counter()
    result = fit(datasets, compile_cache=cache)
    t1 = time.perf_counter()
    tests = variant_tests(result, compile_cache=cache)
    t2 = time.perf_counter()
    return {"seed": seed, "fit_s": t1 - t0, "tests_s": t2 - t1, "converged": bool(result.converged),
            "p": {t.name: t.p_value for t in tests}, "significant": [t.name for t in tests if t.significant]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--truth", default="", help="variants of the truth, comma-separated (default: none)")
    ap.add_argument("--draws", type=int, default=50)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--out", default=None, help="result JSON (a new name if it exists)")
    args = ap.parse_args(argv)
    truth = variant_truth(tuple(m for m in args.truth.split(",") if m))
    clean = noise_free_columns(truth)
    cache: dict = {}
    draws = []
    for k in range(args.draws):
        d = one_draw(truth, args.first_seed + k, clean, cache)
        draws.append(d)
        print(f"draw {k + 1}/{args.draws} (seed {d['seed']}): fit {d['fit_s']:.1f} s, tests {d['tests_s']:.1f} s, "
              f"significant: {', '.join(d['significant']) or 'none'}; "
              + ", ".join(f"{n} p = {p:.2g}" for n, p in d["p"].items()), flush=True)
    counts = {m: sum(m in d["significant"] for d in draws) for m in MECHANISMS}
    print(f"\ntruth: {', '.join(truth.mechanisms) or 'MODEL.md section 3 (no variant)'}; {len(draws)} draws")
    print("| variant | called significant | smallest p |")
    print("|---|---|---|")
    for m in MECHANISMS:
        ps = [d["p"][m] for d in draws if m in d["p"]]
        print(f"| `{m}` | {counts[m]} of {len(ps)} | {min(ps):.2g} |" if ps else f"| `{m}` | not tested | |")
    if args.out:
        out = new_name(Path(args.out))
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"truth": list(truth.mechanisms), "draws": draws, "counts": counts}, indent=1))
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
