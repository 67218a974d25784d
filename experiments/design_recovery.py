"""Issue 39's last "Done when": a designed test still recovers every parameter within 3.5 stderrs.

    python experiments/design_recovery.py DESIGN_DIR --out DIR [--seed 0]

Simulates DESIGN_DIR/design.csv (the handed-back test) with the independent numpy model
(`tests/reference_numpy.py`, scipy's Radau, rtol 1e-9) at data/'s true values
(`identification.data.synthetic.TRUE_VALUES`), the shaft at an angle drawn at random at the
first sample (the bench does not choose it), adds data/'s noise, and fits it with data/'s
steady curves and no other flag than ``--design`` (``ieha fit bench.csv
data/flow_vs_*.csv --design DESIGN_DIR/design.json``). Prints each parameter's error in
standard errors and whether all are within 3.5.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("design_dir")
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    from reference_numpy import NumpyIEHA, piecewise_linear

    from identification.data.synthetic import NOISE, TRUE_VALUES, add_noise, write_csv

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(Path(a.design_dir) / "design.csv") as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    t = np.array([float(r["time_s"]) for r in rows])
    x = np.array([float(r["x_mm"]) for r in rows]) * 1e-3
    fc = np.array([float(r["fc_N"]) for r in rows])
    omega = float(rows[0]["speed_rpm"]) * 2 * math.pi / 60
    theta0 = float(np.random.default_rng(a.seed).uniform(0.0, 2 * math.pi))
    X, _ = piecewise_linear(t, x)
    F, dF = piecewise_linear(t, fc)
    model = NumpyIEHA(dict(TRUE_VALUES), X=X, F_c=F, dF_c=dF, omega=lambda tt: omega,
                      theta=lambda tt: theta0 + omega * tt)
    t0 = time.perf_counter()
    sol = model.solve(t, max_step=1e-4)
    if not sol.success:
        print("the reference simulation failed:", sol.message)
        return 1
    E, _, _, Y, _, P_v, _ = sol.y
    print(f"simulated by Radau in {time.perf_counter() - t0:.0f} s, shaft at {theta0:.3f} rad; peak |E| "
          f"{1e3 * np.max(np.abs(E)):.4f} mm")
    cols = {"time_s": t, "x_mm": x * 1e3, "fc_N": fc, "speed_rpm": np.full_like(t, omega * 60 / (2 * math.pi)),
            "y_mm": Y * 1e3, "p_bar": P_v / 1e5, "e_mm": E * 1e3}
    cols = add_noise(cols, {c: NOISE[c] for c in ("y_mm", "p_bar", "e_mm")}, np.random.default_rng(a.seed + 1))
    bench = write_csv(out / "bench.csv", cols, overwrite=True, comment=f"design_recovery: shaft at {theta0:.4f} rad")
    from identification.cli.main import main as ieha

    code = ieha(["fit", str(bench), str(ROOT / "data" / "flow_vs_speed.csv"), str(ROOT / "data" / "flow_vs_pressure.csv"),
                 "--design", str(Path(a.design_dir) / "design.json"), "--out", str(out / "fit")])
    if code != 0:
        print("ieha fit exited", code)
        return code
    doc = json.loads((out / "fit" / "params.json").read_text())
    worst = 0.0
    for n, v in TRUE_VALUES.items():
        p = doc["parameters"][n]
        z = (p["value"] - v) / p["stderr"]
        worst = max(worst, abs(z))
        print(f"{n:8s} estimate {p['value']:.6g}  truth {v:.6g}  stderr {p['stderr']:.3g} "
              f"({100 * p['stderr'] / abs(p['value']):.3g} %)  error {z:+.2f} stderr")
    print(f"converged: {doc.get('converged')}; largest error {worst:.2f} standard errors "
          f"({'within' if worst <= 3.5 else 'NOT within'} 3.5)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
