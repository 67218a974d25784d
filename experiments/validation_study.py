"""Issue 37: how often does ``ieha validate`` call a held-out file of the fit's own model
inconsistent, and does the band cover 95 % of its samples?

The fit: a params.json of ``ieha fit`` (default: a fit of data/, made here). Held-out
files: noise draws of a loaded step and a two-tone trace (`identification.data.held_out`),
each at a shaft angle drawn at random, simulated from data/'s truth (``--truth data``, the
default: the actuator that data/ was made from, so the fit's own estimation error is in
the comparison, as on a bench), from the fit's own values (``--truth fit``) or from data/'s
truth with the mechanism variants of ``--truth stribeck,...`` (the power of the verdict
against a model the fit lacks). Counts the files called
inconsistent and the coverage of the 95 % band per channel.

    PYTHONPATH=. python experiments/validation_study.py --draws 50 --out results/validation.json
    PYTHONPATH=. python experiments/validation_study.py --truth stribeck,turbulent_leak --draws 5

The result file is never overwritten (a new name is chosen). Prints the table of
docs/validation.md.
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

import numpy as np  # noqa: E402

from identification.cli.validate import read_model  # noqa: E402
from identification.data import load_datasets  # noqa: E402
from identification.data.held_out import held_out_clean, held_out_set  # noqa: E402
from identification.data.synthetic import write_csv  # noqa: E402
from identification.data.variant_sets import variant_truth  # noqa: E402
from identification.validation import validate  # noqa: E402
from stress_suite import new_name  # noqa: E402 (experiments/ is the script's own folder on sys.path)


def fitted_params_json(tmp: Path) -> Path:
    """A plain fit of data/ (as ``ieha fit data/*.csv``)."""
    from identification.cli import main

    out = tmp / "fit"
    code = main(["fit", *sorted(str(p) for p in (ROOT / "data").glob("*.csv")), "--out", str(out)])
    if code != 0:
        raise SystemExit(f"the fit of data/ failed (exit {code})")
    return out / "params.json"


def one_draw(model, truth, seed: int, cache: dict) -> dict:
    """Validate one noise draw of the held-out pair: per file its verdict and per channel its coverage."""
    with tempfile.TemporaryDirectory() as tmp:
        clean = held_out_clean(truth, seed)
        paths = [write_csv(Path(tmp) / name, cols) for name, cols in held_out_set(truth, seed, clean=clean).items()]
        datasets = load_datasets(paths)
        t0 = time.perf_counter()
        v = validate(datasets, model, compile_cache=cache)
    return {"seed": seed, "s": time.perf_counter() - t0,
            "files": {Path(f.path).name: {"verdict": f.verdict,
                                          "coverage": {c.channel: c.coverage_95 for c in f.channels},
                                          "fit_percent": {c.channel: c.fit_percent for c in f.channels},
                                          "reasons": {c.channel: c.reason for c in f.channels
                                                      if c.verdict == "inconsistent"}} for f in v.files}}


def table(draws: list[dict]) -> str:
    files = sorted({n for d in draws for n in d["files"]})
    lines = ["| file | draws | inconsistent | coverage_95 (mean; min-max over channels and draws) | y_mm fit % (min) |",
             "|---|---|---|---|---|"]
    for name in files:
        entries = [d["files"][name] for d in draws]
        bad = sum(e["verdict"] == "inconsistent" for e in entries)
        cov = [c for e in entries for c in e["coverage"].values() if c is not None]
        fit = [e["fit_percent"]["y_mm"] for e in entries]
        lines.append(f"| {name} | {len(entries)} | {bad} | {np.mean(cov):.4f}; {min(cov):.3f}-{max(cov):.3f} "
                     f"| {min(fit):.1f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", help="the fit's params.json (default: a fit of data/ made here)")
    ap.add_argument("--truth", default="data",
                    help="'data' (data/'s truth), 'fit' (the fit's own values) or variants of data/'s truth")
    ap.add_argument("--draws", type=int, default=50)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="result JSON (never overwritten)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        params = Path(args.params) if args.params else fitted_params_json(Path(tmp))
        model, _ = read_model(str(params))
    if args.truth == "fit":
        truth = model.params
    else:
        truth = variant_truth(() if args.truth == "data" else tuple(args.truth.split(",")))
    cache: dict = {}
    draws = []
    for seed in range(args.first_seed, args.first_seed + args.draws):
        d = one_draw(model, truth, seed, cache)
        draws.append(d)
        print(f"seed {seed}: " + ", ".join(f"{n} {e['verdict']}" for n, e in d["files"].items())
              + f" ({d['s']:.1f} s)", flush=True)
    print(table(draws))
    if args.out:
        out = new_name(Path(args.out))
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"truth": args.truth, "params": str(params), "draws": draws}, indent=1))
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
