"""Issue 35, item 3: does the misfit test tell a model misfit from a wrong basin?

For each set, single shooting's first fit from MODEL.md's defaults (the shaft angles
scanned, as `ieha fit` does, without the fallback), then what the first fit itself would
decide: whether it is off the data (`first_fit.wrong_basin`) and what share of its excess
misfit the significant mechanism variants explain (`first_fit.model_misfit`, by the
model-free noise levels). A misfit set should read >= `variant_scores.MISFIT_SHARE`, a
wrong basin below it.

Sets: ``sttu_S``, ``st_S``, ``tu_S``, ``none_S`` (`identification.data.variant_sets` with
Stribeck and turbulent leakage, one of them, or none; seed S) and the clean phase sets by
name (``P16``, ``P5``: first fits in a wrong basin from the defaults).

    PYTHONPATH=. python experiments/misfit_test.py [SET ...] [--out results/misfit.json]

The default sets are those of docs/architecture.md's table. The result file is never
overwritten (a new name is chosen).
"""

from __future__ import annotations

import argparse
import functools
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

from identification.data import load_datasets  # noqa: E402
from identification.data.phase_sets import BY_NAME  # noqa: E402
from identification.data.variant_sets import variant_truth, write_variant_set  # noqa: E402
from identification.fit.first_fit import first_fit, model_misfit, wrong_basin  # noqa: E402
from identification.fit.optimize import FIT_TOLERANCES  # noqa: E402
from identification.fit.setup import build_setup, compile_residuals, run_optimiser  # noqa: E402
from identification.fit.stages import FIT_DT  # noqa: E402
from identification.fit.variant_scores import MISFIT_SHARE  # noqa: E402
from stress_suite import new_name  # noqa: E402 (experiments/ is the script's own folder on sys.path)

DEFAULT_SETS = ("sttu_1", "st_3", "tu_4", "none_2", "P16", "P5")
KINDS = {"sttu": ("stribeck", "turbulent_leak"), "st": ("stribeck",), "tu": ("turbulent_leak",), "none": ()}


def write_set(name: str, where: Path) -> list[Path]:
    if name in BY_NAME:
        return BY_NAME[name].write(where)
    kind, seed = name.split("_")
    return write_variant_set(where, variant_truth(KINDS[kind]), int(seed))


def measure(name: str, where: Path) -> dict:
    setup = build_setup(load_datasets(write_set(name, where)), free=None, fixed=None, sigma=None, method="lm",
                        dt=FIT_DT, base=None, tol=FIT_TOLERANCES, offsets=(), loss="l2", loss_scale=None,
                        initial_state="rest", sensor_lags=(), phase="fit")
    compiled = compile_residuals(setup, None, lambda s: None)
    t0 = time.perf_counter()
    first = first_fit(setup, functools.partial(run_optimiser, setup, compiled, None), starts=1, seed=0,
                      say=lambda s: None, compiled=compiled, shooting_segment_s=0.0, fallback_segment_s=0.0)
    first_s = time.perf_counter() - t0
    result = first.best
    misfit = model_misfit(setup, result)
    return {"set": name, "first_fit_s": first_s, "status": result.status, "iterations": result.iterations,
            "off_data": wrong_basin(setup, compiled, result),
            "variants": list(misfit.variants) if misfit else [], "share": misfit.share if misfit else None,
            "model_misfit": bool(misfit and misfit.is_misfit)}


def table(rows: list[dict]) -> str:
    out = ["| set | first fit | off the data | significant variants | share explained | misfit? |",
           "|---|---|---|---|---|---|"]
    for r in rows:
        share = "-" if r["share"] is None else f"{r['share']:.3f}"
        out.append(f"| {r['set']} | {r['status']}, {r['iterations']} it., {r['first_fit_s']:.0f} s | "
                   f"{r['off_data'] or 'no'} | {', '.join(r['variants']) or 'none'} | {share} | "
                   f"{'yes' if r['model_misfit'] else 'no'} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sets", nargs="*", default=list(DEFAULT_SETS))
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "misfit.json")
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.sets:
            rows.append(measure(name, Path(tmp) / name))
            print(f"{name}: {json.dumps(rows[-1])}", flush=True)
    out = new_name(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"misfit_share": MISFIT_SHARE, "rows": rows}, indent=1))
    print(table(rows))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
