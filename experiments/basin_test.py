"""Issue 24, item 7: the basin test. From random starts (each free parameter drawn
log-uniformly over a decade around its default, inside the search bounds), does the fit
reach the best optimum?

    PYTHONPATH=. python experiments/basin_test.py --files data/*.csv [--starts 20] [--seed 0]
        [--dt S] [--paths single,default] [--out results/basin.json]
        [--offsets CH,...] [--loss l2|huber|cauchy] [--initial-state rest|fit] [--only K1-K2]

Two paths side by side on the same starts: "single", single shooting from the start alone
(``shooting_segment_s=0``: the path before the wrong-basin fallback), and "default", what
``ieha fit`` does (single shooting, then multiple shooting where single shooting ends in a
wrong basin, `identification.fit.first_fit.wrong_basin`). The best optimum is the run of
highest log-likelihood (`FitResult.log_likelihood`, each channel's noise profiled out, under
the fit's loss; the cost itself is not comparable: each fit estimates its own noise
levels); a run reaches it when every
parameter is within 0.1 of its standard errors of the best run's value. Prints a table
per path and writes every run to --out (a new file: an existing one is not overwritten).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import ieha_jax.runtime  # noqa: E402

ieha_jax.runtime.use_compiled_loops()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from ieha_jax import Params  # noqa: E402
from identification.data import load_datasets  # noqa: E402
from identification.fit import fit  # noqa: E402
from identification.fit.objective import search_bounds  # noqa: E402

FREE = ("C_d", "K_leak", "omega_c", "F_C", "b_v", "b_e")


def random_start(rng: np.random.Generator) -> dict[str, float]:
    """Each parameter log-uniform over a decade around its default (x 10^U(-1/2, 1/2)),
    clipped inside its search bounds."""
    base = Params()
    out = {}
    for n in FREE:
        lo, hi = search_bounds(n)
        v = float(getattr(base, n)) * 10.0 ** rng.uniform(-0.5, 0.5)
        out[n] = float(np.clip(v, lo + 1e-3 * (hi - lo) if lo <= 0 else lo * 1.001, hi * 0.999))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--files", nargs="+", required=True)
    ap.add_argument("--starts", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dt", type=float, default=5e-6)
    ap.add_argument("--paths", default="single,default")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--offsets", default="", help="channels with fitted offsets (ieha fit --offsets)")
    ap.add_argument("--loss", default="l2")
    ap.add_argument("--initial-state", default="rest")
    ap.add_argument("--only", default=None, metavar="K1-K2",
                    help="run starts K1 to K2 only (1-based, of the same --starts draws): one slice of a long "
                         "test per process; the slices' --out files together make the whole")
    args = ap.parse_args(argv)
    options = {"offsets": tuple(c for c in args.offsets.split(",") if c), "loss": args.loss,
               "initial_state": args.initial_state}
    if args.out is not None and args.out.exists():
        raise SystemExit(f"--out {args.out} exists; choose another file")
    datasets = load_datasets(args.files)
    rng = np.random.default_rng(args.seed)
    starts = [random_start(rng) for _ in range(args.starts)]
    first, last = 1, len(starts)
    if args.only:
        try:
            first, last = (int(v) for v in args.only.split("-"))
        except ValueError:
            raise SystemExit(f"--only {args.only!r}: expected K1-K2, e.g. 7-13") from None
        if not 1 <= first <= last <= len(starts):
            raise SystemExit(f"--only {args.only}: the starts are numbered 1 to {len(starts)}")
    paths = {"single": 0.0, "default": None}
    runs = []
    for path in args.paths.split(","):
        for k, start in enumerate(starts):
            if not first <= k + 1 <= last:
                continue
            t0 = time.perf_counter()
            try:
                r = fit(datasets, start=start, dt=args.dt, shooting_segment_s=paths[path], **options)
            except Exception as exc:  # a failed fit is a run that missed
                print(f"{path} start {k + 1}: failed ({exc})", file=sys.stderr, flush=True)
                runs.append({"path": path, "start": k, "failed": str(exc)})
                continue
            wall = time.perf_counter() - t0
            rec = {"path": path, "start": k, "ll": r.log_likelihood, "converged": bool(r.converged),
                   "values": dict(zip(r.uncertainty.names, map(float, r.uncertainty.values))),
                   "stderr": dict(zip(r.uncertainty.names, map(float, r.uncertainty.stderr))), "wall_s": wall}
            runs.append(rec)
            print(f"{path} start {k + 1}/{len(starts)}: log-likelihood {rec['ll']:.6g}, "
                  f"{'converged' if r.converged else r.status}, {wall:.1f} s", file=sys.stderr, flush=True)
    ok = [r for r in runs if "ll" in r and all(math.isfinite(v) for v in r["stderr"].values())]
    best = max(ok, key=lambda r: r["ll"])
    print(f"best optimum: log-likelihood {best['ll']:.6g} ({best['path']} start {best['start'] + 1})")
    print("| path | reached the best optimum | converged | median wall [s] | max wall [s] |")
    print("|---|---|---|---|---|")
    for path in args.paths.split(","):
        mine = [r for r in runs if r["path"] == path]
        hits = sum(1 for r in mine if "ll" in r and all(
            abs(r["values"][n] - best["values"][n]) <= 0.1 * best["stderr"][n] for n in best["values"]))
        walls = [r["wall_s"] for r in mine if "wall_s" in r]
        print(f"| {path} | {hits}/{len(mine)} | {sum(1 for r in mine if r.get('converged'))}/{len(mine)} | "
              f"{np.median(walls):.1f} | {max(walls):.1f} |")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"files": args.files, "starts": starts, "runs": runs, "best": best}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
