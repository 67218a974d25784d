"""What the prediction band of ``ieha validate`` costs against one Jacobian of the same
trace (issue 37, item 4: about one Jacobian).

On data/sine_force.csv (0.2 s at 10 kHz), at data/'s fitted values, side by side in one
process, each compiled first and then timed ``--repeats`` times (the best kept: the machine
is noisy):

* ``jacobian``: the fit's compiled residuals and exact Jacobian (`fit.setup.compile_residuals`)
  of the six unknowns and the trace's shaft angle, as each Levenberg-Marquardt step
  evaluates them;
* ``band``: `identification.validation.validate` of the trace at those values (its shaft
  angle refitted), its ``band_s``: the evaluation of the derivatives that the band and the
  checks use; and the whole validation's wall time beside it.

    PYTHONPATH=. python experiments/benchmarks/bench_validation_band.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import ieha_jax.runtime  # noqa: E402

ieha_jax.runtime.use_compiled_loops()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from ieha_jax import Params  # noqa: E402
from identification.data import load_dataset  # noqa: E402
from identification.data.synthetic import NOISE, TRUE_VALUES  # noqa: E402
from identification.fit.objective import sigma_from_file_units  # noqa: E402
from identification.fit.optimize import FIT_TOLERANCES  # noqa: E402
from identification.fit.setup import build_setup, compile_residuals  # noqa: E402
from identification.validation import FittedModel, Settings, validate  # noqa: E402


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    data = load_dataset(ROOT / "data" / "sine_force.csv")
    base = Params().replace(**TRUE_VALUES)
    sigma = sigma_from_file_units({c: NOISE[c] for c in data.measured})
    setup = build_setup([data], free=tuple(TRUE_VALUES), fixed=None, sigma=sigma, method="lm", dt=5e-6,
                        base=base, tol=FIT_TOLERANCES)
    problem = setup.problem
    u = problem.start_coords(TRUE_VALUES)
    t0 = time.perf_counter()
    compiled = compile_residuals(setup, None, lambda s: None)
    sig = setup.sigma_vector(sigma)
    jax.block_until_ready(compiled.residuals_and_jacobian(jnp.asarray(u), sig))
    jac_compile = time.perf_counter() - t0
    jac = best_of(lambda: compiled.residuals_and_jacobian(jnp.asarray(u), sig), args.repeats)
    K = len(u)
    model = FittedModel(params=base, names=tuple(TRUE_VALUES),
                        transforms={n: problem.transforms[n] for n in TRUE_VALUES},
                        cov=np.diag(np.full(len(TRUE_VALUES), 1e-6)), sigma=sigma,
                        sigma_dof={c: math.inf for c in sigma}, settings=Settings())
    cache: dict = {}
    t0 = time.perf_counter()
    first = validate([data], model, compile_cache=cache, dt=5e-6)  # the Jacobian's step (the default is half)
    band_compile = time.perf_counter() - t0
    runs = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        v = validate([data], model, compile_cache=cache, dt=5e-6)
        runs.append((v.timings["band_s"], time.perf_counter() - t0))
    band, whole = min(runs)
    print(f"sine_force.csv, {data.n_samples} samples, {K} directions (6 parameters and the shaft angle)")
    print(f"{'':12s} {'run [s]':>10s} {'first call, compile included [s]':>34s}")
    print(f"{'jacobian':12s} {jac:10.3f} {jac_compile:34.1f}")
    print(f"{'band':12s} {band:10.3f} {first.timings['compile_s']:34.1f}  (the band's program)")
    print(f"{'validate':12s} {whole:10.3f} {band_compile:34.1f}  (the whole validation: nuisance fit, band, checks)")
    print(f"band / jacobian: {band / jac:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
