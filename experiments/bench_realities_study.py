"""Issue 26's acceptance set, fitted as a user would: two traces at 10 kHz from rest with
every bench defect of round 2 (the shaft phase unknown on both: no encoder; a 0.3 ms lag
on p_bar; the speed rippling 0.5 % once a revolution, logged with 3 rpm of noise; ADC
quantisation), and the two steady curves, made by `synthetic.realistic2_datasets` from
other seeds (and, with --truth other, other true values).

    PYTHONPATH=. python experiments/bench_realities_study.py [--seeds 1,2,3] [--phases 1.1,4.0]

For each seed: the plain fit (`fit(files)`, the defaults: phases fitted) and the fit with
`--sensor-lag p_bar`; every parameter's z = (estimate - truth) / standard error, the
lag's z, the fitted phases against the truth, the wall times and their ratio, and
whether the plain fit's warnings name --sensor-lag.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from identification.data import load_datasets  # noqa: E402
from identification.data.synthetic import TRUE_VALUES, BenchDefects2, realistic2_datasets, write_csv  # noqa: E402
from identification.fit import fit  # noqa: E402
from identification.fit.sensor_lag import SensorLag  # noqa: E402
from identification.uncertainty.diagnostics import fit_diagnostics  # noqa: E402
from ieha_jax import Params  # noqa: E402

OTHER_TRUTH = {"C_d": 0.62, "K_leak": 1.3e-13, "omega_c": 60.0, "F_C": 9.0, "b_v": 520.0, "b_e": 1.1}
"""Other true values (within the search bounds) for --truth other."""


def one(seed: int, phases: tuple[float, float], truth: dict, workdir: Path, overrides: dict | None = None,
        fits: tuple[str, ...] = ("plain", "--sensor-lag p_bar")) -> dict:
    defects = BenchDefects2(encoder={}, phase={"valve_step.csv": phases[0], "sine_force.csv": phases[1]},
                            **(overrides or {}))
    cols = realistic2_datasets(seed, params=Params().replace(**truth), defects=defects)
    paths = [write_csv(workdir / f"s{seed}_{name}", c) for name, c in cols.items()]
    data = load_datasets(paths)
    out = {}
    for label, opts in (("plain", {}), ("--sensor-lag p_bar", {"sensor_lags": (SensorLag("p_bar"),)})):
        if label not in fits:
            continue
        t0 = time.perf_counter()
        r = fit(data, **opts)
        wall = time.perf_counter() - t0
        u = r.uncertainty
        z = {n: (u.values[i] - truth[n]) / u.stderr[i] for i, n in enumerate(u.names)}
        lag = r.sensor_lags[0] if r.sensor_lags else None
        th = {Path(r.problem.experiments[e.experiment].name).name.split("_", 1)[1]: (e.value, e.stderr)
              for e in r.initial_states if e.name == "initial_theta"}
        out[label] = dict(z=z, wall=wall, status=r.status, lag=lag, theta=th,
                          names_lag=any("--sensor-lag" in w for w in fit_diagnostics(r).warnings))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--phases", default="1.1,4.0", help="true shaft angles of valve_step, sine_force [rad]")
    ap.add_argument("--truth", choices=("data", "other"), default="data")
    ap.add_argument("--defect", action="append", default=[], metavar="FIELD=VALUE",
                    help="a numeric BenchDefects2 field changed (e.g. speed_noise_rpm=0: what a defect costs)")
    ap.add_argument("--lag-only", action="store_true", help="the --sensor-lag fit alone")
    ap.add_argument("--no-speed-offsets", action="store_true",
                    help="measure without the fitted speed offsets (`fit.setup.SPEED_OFFSETS` off)")
    args = ap.parse_args(argv)
    if args.no_speed_offsets:
        import identification.fit.setup as fit_setup
        fit_setup.SPEED_OFFSETS = False
    overrides = {k: float(v) for k, v in (d.split("=", 1) for d in args.defect)}
    fits = ("--sensor-lag p_bar",) if args.lag_only else ("plain", "--sensor-lag p_bar")
    seeds = [int(s) for s in args.seeds.split(",")]
    phases = tuple(float(x) for x in args.phases.split(","))
    truth = dict(TRUE_VALUES) if args.truth == "data" else OTHER_TRUTH
    print(f"truth {truth}; phases valve_step {phases[0]:g}, sine_force {phases[1]:g} rad; no encoder", file=sys.stderr)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            res = one(seed, phases, truth, Path(tmp), overrides, fits)
            for label, m in res.items():
                worst = max(m["z"], key=lambda n: abs(m["z"][n]))
                lag = m["lag"]
                lag_z = (lag.value_s - 3e-4) / lag.stderr_s if lag is not None else float("nan")
                th = ", ".join(f"{k[:-4]} {v:.3f}+-{se:.3f}" for k, (v, se) in sorted(m["theta"].items()))
                rows.append((seed, label, m["status"], worst, m["z"][worst], lag, lag_z, th, m["wall"],
                             m["names_lag"]))
                print(f"seed {seed} {label}: {m['status']}, worst {worst} z {m['z'][worst]:+.2f}, "
                      f"lag z {lag_z:+.2f}, {th}, {m['wall']:.1f} s", file=sys.stderr)
            if "plain" not in res:
                continue
            ratio = res["--sensor-lag p_bar"]["wall"] / res["plain"]["wall"]
            rows.append((seed, "ratio", "", "", float("nan"), None, float("nan"), "", ratio, None))
    print("| seed | fit | status | worst parameter (z) | lag [ms] (z) | phases fitted [rad] | wall [s] | "
          "warnings name --sensor-lag |")
    print("|---|---|---|---|---|---|---|---|")
    for seed, label, status, worst, z, lag, lag_z, th, wall, names in rows:
        if label == "ratio":
            print(f"| {seed} | lag fit / plain | | | | | {wall:.2f}x | |")
            continue
        lag_s = f"{lag.value_s * 1e3:.4f} ({lag_z:+.2f})" if lag is not None else "-"
        print(f"| {seed} | {label} | {status} | {worst} ({z:+.2f}) | {lag_s} | {th} | {wall:.1f} | "
              f"{'yes' if names else 'no'} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
