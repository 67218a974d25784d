"""Experiment-design study (issue 16, "Done when"): the designed bench test against the references.

    python experiments/design_study.py [--prior PARAMS_JSON] [--duration-s 0.26] [--criterion E]
                                       [--iterations 100] [--starts 1] [--out results/design]
                                       [--warm-starts N] [--screen N] [--screen-draws N]
                                       [--learning-rate S] [--fit-dt S] [--generation-dt S]

The run of issue 16's "Done when" (about 8 min for the design, 1-2 min for the fit, on 2 cores):

    python experiments/design_study.py --criterion E --starts 1 --warm-starts 0 --screen 300 \
        --screen-draws 8 --learning-rate 0.005 --iterations 40 --design-dt 2.5e-6 \
        --fit-dt 1.25e-6 --generation-dt 3.125e-7

(the designed test drives the barrel into its end stops, stiff dynamics: a fit at 2.5e-6 s
of data made at 1.25e-6 s left b_e 0.3-0.4 % off, ~3 stderrs, noise-free; at 1.25e-6 s on
data made at 3.125e-7 s, under 0.05 %, a third of a stderr).

1. The prior: ``ieha fit`` of the seed-like experiments data/*.csv (run here unless
   ``--prior`` names a params.json written by it).
2. The design (`identification.design.run_design`): a 260 ms test at 3000 rpm,
   |X| <= 0.45 mm, |F_c| <= 150 N, 300 Hz, channels y, p, e with the prior's noise
   levels, adding to the two steady flow curves of data/ (``--with``), all six unknowns
   targeted; the references (step + sine, chirp, PRBS, multisine) at their best setting.
3. Prints the predicted relative standard error of every parameter for the design and
   each reference, then simulates the designed test on the synthetic truth
   (`identification.data.synthetic`: TRUE_VALUES, NOISE, at ``--generation-dt``), fits it with
   the two steady curves (`identification.fit` at ``--fit-dt``) and prints the estimates, their errors in
   standard-error units, the fitted against the predicted standard errors, and the
   largest relative standard error against the best reference's.
"""

from __future__ import annotations

import argparse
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

STEADY = [ROOT / "data" / "flow_vs_speed.csv", ROOT / "data" / "flow_vs_pressure.csv"]


def make_prior(out: Path) -> Path:
    from identification.cli.main import main as ieha

    target = out / "prior"
    if (target / "params.json").exists():
        return target / "params.json"
    files = sorted(str(p) for p in (ROOT / "data").glob("*.csv"))
    code = ieha(["fit", *files, "--out", str(target), "--overwrite"])
    if code != 0:
        raise SystemExit(f"the prior fit failed (exit {code})")
    return target / "params.json"


def fit_synthetic(x, fc, limits, prior_path: Path, seed: int = 7, *, generation_dt: float, fit_dt: float):
    """The designed test simulated on the truth plus noise, fitted with the steady curves,
    from the prior (the design's linearisation point; from the defaults the fit of the
    260 ms design went to another optimum).

    The steps: a design that pins b_e to ~0.15 % needs a fit whose integrator error is
    smaller than that. Measured on the 260 ms design (noise-free data at 2.5e-6 or
    1.25e-6 s, fitted at the fit's default 5e-6 s): b_e +2.0 %, K_leak +0.7-0.9 %, F_C
    -0.3-0.5 %, 15-90 standard errors; the same data made at 5e-6 s are recovered exactly.
    So the data are made at ``generation_dt`` (finer than the fit's, no inverse crime) and
    fitted at ``fit_dt`` (``ieha fit --dt``)."""
    from identification.data.params_io import read_params

    from identification import load_datasets
    from identification.fit import fit
    from identification.data.synthetic import NOISE, TRUE_VALUES, add_noise, trace_columns, write_csv
    from ieha_jax import Params

    truth = Params().replace(**TRUE_VALUES)
    t = limits.times()
    cols = trace_columns(t, np.asarray(x) * 1e3, np.asarray(fc), limits.omega * 60 / (2 * np.pi), truth,
                         dt=generation_dt)
    cols = add_noise(cols, {c: NOISE[c] for c in ("y_mm", "p_bar", "e_mm")}, np.random.default_rng(seed))
    with tempfile.TemporaryDirectory() as tmp:
        path = write_csv(Path(tmp) / "design_synthetic.csv", cols)
        datasets = load_datasets([str(path)] + [str(p) for p in STEADY])
        return fit(datasets, base=read_params(str(prior_path)), dt=fit_dt), TRUE_VALUES


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prior", type=Path)
    ap.add_argument("--duration-s", type=float, default=0.26)
    ap.add_argument("--criterion", default="E")
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--starts", type=int, default=1)
    ap.add_argument("--warm-starts", type=int, default=None)
    ap.add_argument("--screen", type=int, default=0)
    ap.add_argument("--screen-draws", type=int, default=0)
    ap.add_argument("--learning-rate", type=float, default=0.05)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fit-dt", type=float, default=2.5e-6, help="step of the verification fit [s]")
    ap.add_argument("--generation-dt", type=float, default=1.25e-6, help="step the synthetic data are made at [s]")
    ap.add_argument("--design-dt", type=float, default=None,
                    help="step of the design's information (ieha design --fit-dt; default --fit-dt)")
    ap.add_argument("--reuse-design", action="store_true",
                    help="skip the design when OUT/design/design.json exists: fit and report it again")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "design")
    args = ap.parse_args(argv)
    from identification.cli.main import main as ieha

    args.out.mkdir(parents=True, exist_ok=True)
    prior = args.prior or make_prior(args.out)
    t0 = time.perf_counter()
    if args.reuse_design and (args.out / "design" / "design.json").exists():
        return report(args.out / "design", prior, args)
    code = ieha(["design", "--out", str(args.out / "design"), "--overwrite", "--params", str(prior),
                 "--duration-s", str(args.duration_s), "--criterion", args.criterion,
                 *_descent_options(args),
                 "--with", *map(str, STEADY)]) if _registered() else _run_direct(args, prior)
    if code != 0:
        return code
    print(f"design computed in {time.perf_counter() - t0:.0f} s")
    return report(args.out / "design", prior, args)


def _descent_options(args) -> list[str]:
    opts = ["--iterations", str(args.iterations), "--starts", str(args.starts), "--screen", str(args.screen),
            "--screen-draws", str(args.screen_draws),
            "--learning-rate", str(args.learning_rate), "--seed", str(args.seed)]
    opts += ["--fit-dt", f"{args.fit_dt if args.design_dt is None else args.design_dt:g}"]
    return opts + ([] if args.warm_starts is None else ["--warm-starts", str(args.warm_starts)])


def _registered() -> bool:
    from identification.cli.main import SUBCOMMANDS

    return "design" in SUBCOMMANDS


def _run_direct(args, prior) -> int:
    """``ieha design`` through its module while it is not yet in the command registry."""
    import argparse as _ap

    from identification.cli import design
    from identification.cli.main import _use_compilation_cache

    _use_compilation_cache(jax)
    parser = _ap.ArgumentParser(prog="ieha")
    sub = parser.add_subparsers()
    design.add_parser(sub)
    ns = parser.parse_args(["design", "--out", str(args.out / "design"), "--overwrite", "--params", str(prior),
                            "--duration-s", str(args.duration_s), "--criterion", args.criterion,
                            *_descent_options(args),
                            "--with", *map(str, STEADY)])
    return design.run(ns)


def report(design_dir: Path, prior_path: Path, args) -> int:
    import json

    from identification.design import SignalLimits

    doc = json.loads((design_dir / "design.json").read_text())
    names = list(doc["predicted_rel_stderr"])
    refs = doc["references"]
    header = ["parameter", "design"] + [r for r in refs]
    print("\npredicted relative standard error [%] (with the two steady curves)")
    print("  ".join(f"{h:>14}" for h in header))
    for n in names:
        row = [n, f"{100 * doc['predicted_rel_stderr'][n]:.3g}"]
        row += [f"{100 * refs[r]['predicted_rel_stderr'][n]:.3g}" for r in refs]
        print("  ".join(f"{c:>14}" for c in row))
    print("  ".join(f"{c:>14}" for c in ["setting", ""] + [_setting(refs[r]) for r in refs]))
    import csv

    with open(design_dir / "design.csv") as fh:
        rows = [r for r in csv.DictReader(line for line in fh if not line.startswith("#"))]
    x = np.array([float(r["x_mm"]) for r in rows]) * 1e-3
    fc = np.array([float(r["fc_N"]) for r in rows])
    lim = doc["limits"]
    limits = SignalLimits(duration=lim["duration_s"], omega=lim["speed_rpm"] * 2 * np.pi / 60,
                          x_max=lim["x_max_mm"] * 1e-3, fc_max=lim["fc_max_N"], bandwidth=lim["bandwidth_hz"])
    print(f"\nfit of synthetic data from the designed test (truth of data/, noise of data/, made at dt = "
          f"{args.generation_dt:g} s) with the steady curves, fitted at dt = {args.fit_dt:g} s")
    t0 = time.perf_counter()
    result, truth = fit_synthetic(x, fc, limits, prior_path, generation_dt=args.generation_dt, fit_dt=args.fit_dt)
    unc = result.uncertainty
    print(f"{'parameter':>10} {'truth':>12} {'estimate':>12} {'stderr':>10} {'predicted':>10} "
          f"{'se/pred':>8} {'error/se':>9}")
    for i, n in enumerate(unc.names):
        se, pred = unc.stderr[i], doc["predicted_stderr"][n]
        print(f"{n:>10} {truth[n]:>12.5g} {unc.values[i]:>12.5g} {se:>10.3g} {pred:>10.3g} {se / pred:>8.3f} "
              f"{(unc.values[i] - truth[n]) / se:>+9.2f}")
    worst_design = max(unc.stderr[i] / abs(unc.values[i]) for i in range(len(unc.names)))
    best_ref = min(refs, key=lambda r: max(refs[r]["predicted_rel_stderr"].values()))
    worst_ref = max(refs[best_ref]["predicted_rel_stderr"].values())
    print(f"fit in {time.perf_counter() - t0:.0f} s; largest rel. stderr: design (fitted) {100 * worst_design:.3g} %, "
          f"best reference ({best_ref}, predicted) {100 * worst_ref:.3g} %: {worst_ref / worst_design:.2f}x smaller")
    return 0


def _setting(ref: dict) -> str:
    return ",".join(f"{v:g}" for v in ref["setting"].values())


if __name__ == "__main__":
    sys.exit(main())
