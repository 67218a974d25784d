"""PI gain tuning study (issue 4): gradient tuning against the seed's gains and the baselines.

    python experiments/tune_gains.py [PARAMS_JSON] [--out results/tune] [--quick] [--dt-study]

Runs ``ieha tune`` (identification/cli/tune.py) on

1. the nominal model: a 10 mm step, no external force, X_max = 1 mm, 2 s
   (``OUT/nominal``), with the grid-search baseline (and its landscape plot);
2. the nominal model with a load step, F_c = 200 N at 1 s (``OUT/nominal_load``): the
   case where the integral gain has work to do;
3. the fitted model, when ``PARAMS_JSON`` (default ``results/fit/params.json``) exists
   (``OUT/fit``), and, when that file has a covariance, robust tuning over 8 parameter
   sets drawn from it (``OUT/fit_robust``).

For each study it also runs scipy's Nelder-Mead on the same objective (when scipy is
installed) and prints gradient tuning, the grid search and Nelder-Mead side by side:
gains, objective, simulations. ``--dt-study`` measures the objective and the metrics
against dt (the numbers of `identification.tuning.DT_STUDY`); ``--quick`` shortens
every scenario for a smoke run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _study(name, out, cli_args, *, nelder_mead=True):
    from identification import tuning as T
    from identification.cli import main
    from identification.data.params_io import read_fit_document, read_params
    from identification.uncertainty.sampling import read_covariance, sample_params

    folder = out / name
    print(f"\n=== {name}: ieha tune {' '.join(cli_args)}", flush=True)
    rc = main(["tune", "--out", str(folder), "--overwrite", "--baseline", "grid", *cli_args])
    if rc != 0:
        print(f"{name}: ieha tune exited with {rc}", flush=True)
        return None
    doc = json.loads((folder / "gains.json").read_text())
    rows = [("gradient (" + doc["optimizer"]["method"] + ")", doc["kp"], doc["ki"], doc["objective"]["after"],
             doc["optimizer"]["simulations"], doc["optimizer"]["wall_time_s"]),
            ("grid search", doc["baselines"]["grid"]["kp"], doc["baselines"]["grid"]["ki"],
             doc["baselines"]["grid"]["objective"], doc["baselines"]["grid"]["simulations"],
             doc["baselines"]["grid"]["wall_time_s"])]
    if nelder_mead:
        try:
            import scipy  # noqa: F401
        except ImportError:
            print("scipy is not installed: no Nelder-Mead baseline")
        else:
            # The same objective as the CLI's (same scenario, weights, model, draws).
            args = _cli_namespace(cli_args)
            sc = T.StepScenario(y_step=args.yref_mm * 1e-3, duration=args.duration_s, force=args.fc_N,
                                force_time=args.fc_time_s, dt=args.dt_s, sample_dt=max(2e-4, args.dt_s))
            params = read_params(args.params).replace(X_max=args.xmax_mm * 1e-3)
            base = params
            if args.robust:
                cov = read_covariance(read_fit_document(args.params), params)
                base = sample_params(params, cov, args.robust, seed=args.robust_seed)
            fun = T.make_objective(base, sc, T.CostWeights.parse(args.weights),
                                   scales=T.CostScales.for_scenario(params, sc), robust=args.robust_aggregate)
            t0 = time.time()
            nm = T.nelder_mead(fun)
            n = max(1, args.robust)
            rows.append(("Nelder-Mead (scipy)", nm.kp, nm.ki, nm.cost, nm.simulations * n, round(time.time() - t0, 1)))
            doc["baselines"]["nelder-mead"] = {"kp": nm.kp, "ki": nm.ki, "objective": nm.cost,
                                               "simulations": nm.simulations * n, "trace": list(nm.trace)}
            (folder / "baselines_nelder_mead.json").write_text(json.dumps(doc["baselines"]["nelder-mead"], indent=2))
            _plot_search(folder / "search_comparison.png", doc, nm, n)
    seed = doc["objective"]["before"]
    print(f"\n{name}: objective with the seed's gains {seed:.9g}")
    print(f"{'method':<22} {'k_p [m/m]':>11} {'k_i [1/s]':>11} {'objective':>14} {'simulations':>12} {'wall [s]':>9}")
    for r in rows:
        print(f"{r[0]:<22} {r[1]:>11.5g} {r[2]:>11.5g} {r[3]:>14.9g} {r[4]:>12d} {r[5]:>9.1f}")
    best_other = min(r[3] for r in rows[1:])
    rel = (rows[0][3] - best_other) / best_other
    print(f"gradient vs best baseline: {rel:+.2e} relative objective, "
          f"{rows[0][4]} against {min(r[4] for r in rows[1:])}-{max(r[4] for r in rows[1:])} simulations")
    ms, mt = doc["metrics"]["seed"], doc["metrics"]["tuned"]
    print(f"settling (2 %): seed {ms['settling_time']} s, tuned {mt['settling_time']} s "
          f"(bound {doc['bound'].get('bang_reach_time')} s); overshoot: seed {ms['overshoot']:.3g} %, "
          f"tuned {mt['overshoot']:.3g} %")
    return doc


def _plot_search(path, doc, nm, n_sets):
    """cost_history.png of the CLI with both baselines: grid search and Nelder-Mead."""
    from identification import tuning as T
    from identification.report.tune_plots import plot_cost_history

    hist = tuple(T.IterationRecord(r["iteration"], r["kp"], r["ki"], r["objective"], r["grad_norm"],
                                   r["simulations"] // n_sets) for r in doc["optimizer"]["history"])
    res = T.TuneResult(doc["kp"], doc["ki"], doc["objective"]["before"], doc["objective"]["after"], hist,
                       hist[-1].simulations, True, doc["optimizer"]["reason"])
    g = doc["baselines"]["grid"]
    grid = T.BaselineResult("grid", g["kp"], g["ki"], g["objective"], g["simulations"] // n_sets,
                            tuple(float("inf") if v is None else v for v in g["trace"]))
    plot_cost_history(path, res, grid, n_sets=n_sets, extra_baselines=[nm])
    print(f"wrote {path}")


def _cli_namespace(cli_args):
    from identification.cli import build_parser

    return build_parser().parse_args(["tune", "--out", "unused", *cli_args])


def dt_study(tuned=(0.5416, 2e-8), quick: bool = False):
    """Objective, metrics and gradient of the seed's and the tuned gains against dt, and the
    cost of a forward run, a forward-mode and a reverse-mode gradient (DT_STUDY)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from ieha_jax import Params
    from identification import tuning as T

    p = Params()
    w = T.CostWeights()
    base = T.StepScenario(duration=0.4 if quick else 2.0)
    scales = T.CostScales.for_scenario(p, base)
    x_seed = jnp.log(jnp.asarray(T.SEED_GAINS))

    print("\n=== cost of one evaluation (default scenario, dt = 1e-4 s, seed's gains; median of 3)")
    f = T.make_objective(p, base, w, scales=scales)
    for name, fn in (("forward run", jax.jit(f)),
                     ("value + gradient, forward mode", jax.jit(jax.value_and_grad(T.forward_mode(f)))),
                     ("value + gradient, reverse mode", jax.jit(jax.value_and_grad(f)))):
        jax.block_until_ready(fn(x_seed))
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(x_seed))
            times.append(time.perf_counter() - t0)
        print(f"{name:<32} {np.median(times):7.3f} s", flush=True)

    dts = (2e-5, 1e-4) if quick else (1e-5, 2e-5, 5e-5, 1e-4)
    print("\n=== time-step study (nominal model, 10 mm step, 0.2 ms samples)")
    print(f"{'gains':<24} {'dt [s]':>8} {'objective':>14} {'dJ/dlog k_p':>12} {'rise [s]':>10} {'settling [s]':>12} "
          f"{'overshoot [%]':>13} {'peak jerk':>10}")
    for gains in (T.SEED_GAINS, tuned):
        x = jnp.log(jnp.asarray(gains))
        for dt in dts:
            sc = base.replace(dt=dt)
            tr = T.simulate_step(p.replace(k_p=gains[0], k_i=gains[1]), sc)
            vg = jax.jit(jax.value_and_grad(T.forward_mode(T.make_objective(p, sc, w, scales=scales))))
            J, g = vg(x)
            m = T.trajectory_metrics(tr, sc)
            print(f"{'(%.5g, %.3g)' % gains:<24} {dt:>8.0e} {float(J):>14.8g} {float(g[0]):>12.3e} "
                  f"{m['rise_time']:>10.6f} {m['settling_time']:>12.6f} {m['overshoot']:>13.5g} "
                  f"{m['peak_jerk']:>10.5g}", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("params", nargs="?", default=str(ROOT / "results" / "fit" / "params.json"),
                    help="params.json of ieha fit (default results/fit/params.json, used when it exists)")
    ap.add_argument("--out", default=str(ROOT / "results" / "tune"), help="output folder")
    ap.add_argument("--quick", action="store_true", help="short scenarios (smoke run)")
    ap.add_argument("--dt-study", action="store_true", help="also run the time-step study")
    ap.add_argument("--robust", type=int, default=8, help="parameter sets for robust tuning (default 8)")
    args = ap.parse_args(argv)

    import ieha_jax.runtime

    ieha_jax.runtime.use_compiled_loops()  # before JAX's first computation
    import jax

    jax.config.update("jax_enable_x64", True)
    out = Path(args.out)
    quick = ["--duration-s", "0.4", "--grid-n", "4", "--max-iter", "8"] if args.quick else []
    t0 = time.time()
    nominal = _study("nominal", out, [*quick])
    load = ["--fc-N", "200", "--fc-time-s", "0.2" if args.quick else "1.0"]
    _study("nominal_load", out, [*load, *quick])
    params = Path(args.params)
    if params.exists():
        _study("fit", out, ["--params", str(params), *quick])
        from identification.data.params_io import read_fit_document

        if "covariance" in read_fit_document(params) and args.robust:
            _study("fit_robust", out, ["--params", str(params), "--robust", str(args.robust), *quick])
        else:
            print(f"\n{params} has no covariance: no robust study")
    else:
        print(f"\nno fitted model at {params}: the fitted-model study is skipped (run ieha fit first)")
    if args.dt_study:
        dt_study((nominal["kp"], nominal["ki"]) if nominal else (0.5416, 2e-8), args.quick)
    print(f"\nall studies done in {time.time() - t0:.0f} s; outputs under {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
