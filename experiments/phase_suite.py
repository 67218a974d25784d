"""Issue 35, item 5: the phase-robustness suite. Clean bench sets whose traces start at
shaft angles over the whole circle (0 included), steps with and without e_mm, 2-20 kHz,
five truths (`identification.data.phase_sets.SETS`), each fitted as a new user would:
a plain ``ieha fit FILES`` (the shaft angles fitted, the default), and with
``--phase zero`` where every angle is 0 (the time to compare with).

    PYTHONPATH=. python experiments/phase_suite.py --out results/phase [--sets P1,P2,...]
    PYTHONPATH=. python experiments/phase_suite.py --out results/draws --sets P1 --draws 6

With ``--draws N`` each named set is refitted on N fresh noise draws of the same design
(seeds seed + 1000 k), plainly and with ``--phase zero`` where its angles are all 0, and
the calibration of its error bars is printed: each parameter's z spread over the draws
and the mean Mahalanobis distance squared (z' C^-1 z with C the fit's correlation, whose
expectation is the number of parameters).

Every set's files are written to OUT/SET/ (an existing set directory is read, not
rewritten) and its result to OUT/SET/result.json (a new name if one exists). A set
passes when every parameter is within 3.5 standard errors of its truth and each angle
within max(0.05 rad, 3.5 standard errors) around the circle. Prints the table of
docs/real-bench-data.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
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

from identification.data import load_datasets  # noqa: E402
from identification.data.phase_sets import BY_NAME, SETS, Z_LIMIT  # noqa: E402
from identification.fit import fit  # noqa: E402
from stress_suite import new_name  # noqa: E402 (experiments/ is the script's own folder on sys.path)


def run_set(s, out: Path, phase: str = "fit", say=None) -> dict:
    files = s.write(out / s.name)
    w0, c0 = time.perf_counter(), time.process_time()
    res = fit(load_datasets(files), phase=phase, progress=say)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    z = s.z_scores(res.uncertainty)
    worst = max(z, key=lambda n: abs(z[n]))
    angles = s.angle_errors(res) if phase == "fit" else {}
    angles_ok = all(d <= tol for d, tol in angles.values())
    u = res.uncertainty
    keep = [k for k, n in enumerate(u.names) if n in z]
    zv = np.array([z[u.names[k]] for k in keep])
    corr = np.asarray(u.correlation)[np.ix_(keep, keep)]
    mahalanobis2 = float(zv @ np.linalg.solve(corr, zv)) if np.all(np.isfinite(corr)) and np.all(np.isfinite(zv)) \
        else float("inf")
    return {"set": s.name, "what": s.what, "truth": s.truth, "seed": s.seed, "phase": phase,
            "files": [str(f) for f in files], "z": z, "max_abs_z": abs(z[worst]), "worst": worst,
            "mahalanobis2": mahalanobis2,
            "angles": {f: {"error_rad": d, "allowed_rad": tol} for f, (d, tol) in angles.items()},
            "converged": bool(res.converged), "status": res.status,
            "log_likelihood": getattr(res, "log_likelihood", None), "warnings": list(res.warnings),
            "wall_s": wall, "cpu_s": cpu, "fit_s": float(res.fit_s), "compile_s": float(res.compile_s),
            "chaotic": chaotic_traces(res),
            "passes": bool(abs(z[worst]) <= Z_LIMIT and angles_ok and res.converged)}


def chaotic_traces(res) -> list[str]:
    """The traces called chaotic at the fit's end (`identification.uncertainty.sensitivity`)."""
    from identification.uncertainty.sensitivity import chaotic_traces as chaotic

    return [Path(res.problem.experiments[i].name).name for i in chaotic(res)]


def table(rows: list[dict], zero: dict[str, dict]) -> str:
    lines = ["| set | traces | truth | max \\|z\\| (parameter) | worst angle error / allowed [rad] | converged | "
             "wall [s] | `--phase zero` wall [s] | passes |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        worst = max(r["angles"].values(), key=lambda a: a["error_rad"] / a["allowed_rad"])
        z0 = zero.get(r["set"])
        zero_wall = f"{z0['wall_s']:.0f}" if z0 else "-"
        lines.append(f"| {r['set']} | {r['what']} | {r['truth']} | {r['max_abs_z']:.2f} ({r['worst']}) | "
                     f"{worst['error_rad']:.3g} / {worst['allowed_rad']:.3g} | "
                     f"{'yes' if r['converged'] else r['status']} | {r['wall_s']:.0f} | "
                     f"{zero_wall} | {'yes' if r['passes'] else '**no**'}"
                     + (f" (chaotic: {', '.join(r['chaotic'])})" if r.get("chaotic") else "") + " |")
    return "\n".join(lines)


def run_draws(s, n: int, out: Path) -> None:
    """Fit ``n`` fresh noise draws of set ``s``, plainly and (at angle 0) with --phase
    zero, and print the calibration of their error bars."""
    modes = ("fit", "zero") if not any(s.phases.values()) else ("fit",)
    rows = {m: [] for m in modes}
    for k in range(n):
        d = dataclasses.replace(s, name=f"{s.name}-draw{k + 1}", seed=s.seed + 1000 * (k + 1))
        for m in modes:
            r = run_set(d, out, phase=m)
            new_name(out / d.name / f"result-{m}.json").write_text(json.dumps(r, indent=1))
            rows[m].append(r)
            print(f"draws: {d.name} --phase {m}: max |z| {r['max_abs_z']:.2f} ({r['worst']}), "
                  f"Mahalanobis^2 {r['mahalanobis2']:.2f}, {r['status']}, wall {r['wall_s']:.0f} s"
                  + ("" if r["passes"] else "; FAILS"), flush=True)
    print("| --phase | draws pass | " + " | ".join(f"z spread {p}" for p in rows[modes[0]][0]["z"])
          + " | mean Mahalanobis^2 | mean wall [s] |")
    print("|---" * (len(rows[modes[0]][0]["z"]) + 4) + "|")
    for m, rs in rows.items():
        names = list(rs[0]["z"])
        spread = [float(np.std([r["z"][p] for r in rs], ddof=1)) for p in names]
        print(f"| {m} | {sum(r['passes'] for r in rs)}/{len(rs)} | " + " | ".join(f"{v:.2f}" for v in spread)
              + f" | {np.mean([r['mahalanobis2'] for r in rs]):.2f} | {np.mean([r['wall_s'] for r in rs]):.0f} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--sets", default=",".join(s.name for s in SETS))
    ap.add_argument("--no-zero", action="store_true", help="skip the --phase zero fits of the sets at angle 0")
    ap.add_argument("--verbose", action="store_true", help="print the fits' progress lines")
    ap.add_argument("--draws", type=int, default=0, help="refit each set on this many fresh noise draws "
                    "and print the calibration of its error bars")
    args = ap.parse_args(argv)
    names = [n.strip() for n in args.sets.split(",") if n.strip()]
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        ap.error(f"unknown set(s) {unknown}; the sets are {', '.join(BY_NAME)}")
    if args.draws:
        for n in names:
            run_draws(BY_NAME[n], args.draws, args.out)
        return 0
    rows, zero = [], {}
    say = (lambda line: print(f"    {line}", flush=True) if "iter " not in line else None) if args.verbose else None
    for k, n in enumerate(names):
        s = BY_NAME[n]
        print(f"phase suite: set {k + 1}/{len(names)}: {s.name}, {s.what} (truth {s.truth})", flush=True)
        row = run_set(s, args.out, say=say)
        path = new_name(args.out / s.name / "result.json")
        path.write_text(json.dumps(row, indent=1))
        print(f"phase suite: {s.name}: max |z| {row['max_abs_z']:.2f} ({row['worst']}), angles "
              + ", ".join(f"{f} {a['error_rad']:.3g}/{a['allowed_rad']:.3g}" for f, a in row["angles"].items())
              + f", {row['status']}, wall {row['wall_s']:.0f} s; {'passes' if row['passes'] else 'FAILS'}",
              flush=True)
        rows.append(row)
        if not args.no_zero and not any(s.phases.values()):
            zero[s.name] = run_set(s, args.out, phase="zero")
            print(f"phase suite: {s.name} with --phase zero: wall {zero[s.name]['wall_s']:.0f} s, max |z| "
                  f"{zero[s.name]['max_abs_z']:.2f}", flush=True)
    print(table(rows, zero))
    failed = [r["set"] for r in rows if not r["passes"]]
    print(f"phase suite: {len(rows) - len(failed)}/{len(rows)} sets pass"
          + (f"; not: {', '.join(failed)}" if failed else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
