"""Make the synthetic measurement files of data/ (or data/realistic/) from stated true values.

    python experiments/make_synthetic_data.py [--out data] [--seed 2026] [--overwrite]
    python experiments/make_synthetic_data.py --realistic [--out data/realistic] [--seed 2026] [--overwrite]
    python experiments/make_synthetic_data.py --realistic2 [--out data/realistic2] [--seed 2026] [--overwrite]

The files are simulated with identification.data.synthetic.TRUE_VALUES (all other
parameters at MODEL.md's values) at a step of 2.5e-6 s, sampled at 10 kHz
(transients), with white Gaussian noise of identification.data.synthetic.NOISE.
data/README.md states the same values.

With --realistic: the same files with the same noise, plus a real bench's defects
(issue 13; identification.data.synthetic.realistic_datasets): per-file sensor offsets,
isolated pressure spikes, and a trace recorded from 25 ms into its test. The
README.md written beside them states every defect (values, files, samples, seed).

With --realistic2 (issue 26; identification.data.synthetic.realistic2_datasets): the
traces at 10 kHz from rest with a 0.3 ms lag on p_bar, a speed rippling 0.5 % once a
revolution logged with 3 rpm of noise, ADC quantisation, and an encoder column on
valve_step.csv (whose shaft starts at 1.1 rad).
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
from identification.data.params_io import write_text_atomic
from identification.data.synthetic import (NOISE, SCENARIOS, TRUE_VALUES, BenchDefects2, add_noise,
                                           realistic2_datasets, realistic2_readme, realistic_datasets,
                                           realistic_readme, write_csv)


def clean_files(seed: int) -> dict[str, dict]:
    """The columns of data/'s files (noise drawn in SCENARIOS order from the seed)."""
    params = Params().replace(**TRUE_VALUES)
    rng = np.random.default_rng(seed)
    return {name: add_noise(make(params), NOISE, rng) for name, make in SCENARIOS.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="output folder (default data, or data/realistic with --realistic)")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--realistic", action="store_true", help="write the realistic bench variant (issue 13)")
    ap.add_argument("--realistic2", action="store_true",
                    help="write the second bench variant (issue 26): p_bar lag, speed ripple and noise, "
                         "quantisation, an encoder column")
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)
    if args.realistic2:
        return _write_realistic2(Path(args.out or "data/realistic2"), args.seed, args.overwrite)
    out = Path(args.out or ("data/realistic" if args.realistic else "data"))
    comment = (f"SYNTHETIC data made by experiments/make_synthetic_data.py (seed {args.seed}); "
               f"true values {TRUE_VALUES}; noise {NOISE} (file units)")
    if args.realistic:
        made = realistic_datasets(args.seed)
        files = made.columns
        comment += "; realistic bench variant: sensor offsets, spikes, late start (see README.md beside it)"
    else:
        files = clean_files(args.seed)
    out.mkdir(parents=True, exist_ok=True)
    readme = out / "README.md"
    if args.realistic and readme.exists() and not args.overwrite:
        print(f"error: {readme} exists; pass --overwrite to replace it", file=sys.stderr)
        return 2
    for name, cols in files.items():
        try:
            write_csv(out / name, cols, comment=comment, overwrite=args.overwrite)
        except FileExistsError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {out / name} ({len(next(iter(cols.values())))} rows)", file=sys.stderr)
    if args.realistic:
        write_text_atomic(readme, realistic_readme(made))
        print(f"wrote {readme}", file=sys.stderr)
    return 0


def _write_realistic2(out: Path, seed: int, overwrite: bool) -> int:
    defects = BenchDefects2()
    comment = (f"SYNTHETIC data made by experiments/make_synthetic_data.py --realistic2 (seed {seed}); true values "
               f"{TRUE_VALUES}; noise {NOISE} (file units); defects: {defects} (see README.md beside it)")
    out.mkdir(parents=True, exist_ok=True)
    readme = out / "README.md"
    if readme.exists() and not overwrite:
        print(f"error: {readme} exists; pass --overwrite to replace it", file=sys.stderr)
        return 2
    for name, cols in realistic2_datasets(seed, defects=defects).items():
        write_csv(out / name, cols, comment=comment, overwrite=overwrite)
        print(f"wrote {out / name} ({len(next(iter(cols.values())))} rows)", file=sys.stderr)
    write_text_atomic(readme, realistic2_readme(seed, defects))
    print(f"wrote {readme}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
