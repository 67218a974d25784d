"""Make the synthetic measurement files of data/ from stated true values.

    python experiments/make_synthetic_data.py [--out data] [--seed 2026] [--overwrite]

The files are simulated with identification.synthetic.TRUE_VALUES (all other
parameters at MODEL.md's values) at a step of 2.5e-6 s, sampled at 10 kHz
(transients), with white Gaussian noise of identification.synthetic.NOISE.
data/README.md states the same values.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import ieha_jax.runtime

ieha_jax.runtime.use_compiled_loops()  # before JAX's first computation (ieha_jax.runtime)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from ieha_jax import Params  # noqa: E402
from identification.synthetic import NOISE, SCENARIOS, TRUE_VALUES, add_noise, write_csv  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="data")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)
    params = Params().replace(**TRUE_VALUES)
    rng = np.random.default_rng(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, make in SCENARIOS.items():
        cols = add_noise(make(params), NOISE, rng)
        comment = (f"SYNTHETIC data made by experiments/make_synthetic_data.py (seed {args.seed}); "
                   f"true values {TRUE_VALUES}; noise {NOISE} (file units)")
        try:
            write_csv(out / name, cols, comment=comment, overwrite=args.overwrite)
        except FileExistsError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {out / name} ({len(next(iter(cols.values())))} rows)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
