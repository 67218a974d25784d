"""Issue 24, item 6: the stress suite. Bench sets of other truths, sampling rates, late
starts, unknown shaft phases and a closed loop, made by
`identification.data.synthetic.realistic_datasets` (offsets and spikes as in
data/realistic), each fitted the way a user remedies a real bench's files:
``ieha fit ... --offsets p_bar,e_mm --loss huber --initial-state fit``.

    PYTHONPATH=. python experiments/stress_suite.py --out results/stress [--sets S1,S2,...] [--dt S]

The sets are `identification.data.stress_sets.SETS`. Every set's files are written to
OUT/SET/ (an existing set directory is read, not rewritten: rerunning fits the same
files) and its result to OUT/SET/result.json (a new name if one exists: nothing is
overwritten). Prints, per set, the largest |z| =
|estimate - truth| / standard error over the six loss parameters (the criterion: at most
3.5), the parameter where it is, whether the fit says converged, and wall and CPU seconds.
The tests run two of these sets (tests/fit/test_stress_sets.py); docs/multiple-shooting.md
has the table of all of them.
"""

from __future__ import annotations

import argparse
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

from identification.data import load_datasets  # noqa: E402
from identification.data.stress_sets import BY_NAME, SETS, TRUTHS, Z_LIMIT  # noqa: E402
from identification.fit import fit  # noqa: E402

def run_set(s, out: Path, dt: float | None, say=print) -> dict:
    files = s.write(out / s.name)
    kw = {} if dt is None else {"dt": dt}
    w0, c0 = time.perf_counter(), time.process_time()
    res = fit(load_datasets(files), offsets=("p_bar", "e_mm"), loss="huber", initial_state="fit",
              progress=lambda line: say(f"  {s.name}: {line}") if "iter " not in line else None, **kw)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    unc = res.uncertainty
    est = {n: (float(v), float(e)) for n, v, e in zip(unc.names, unc.values, unc.stderr) if n in TRUTHS[s.truth]}
    z = s.z_scores(unc)
    worst = max(z, key=lambda n: abs(z[n]))
    return {"set": s.name, "what": s.what, "truth": TRUTHS[s.truth], "seed": s.seed, "dt": res.dt,
            "files": [str(f) for f in files], "estimates": est, "z": z, "max_abs_z": abs(z[worst]),
            "worst": worst, "converged": bool(res.converged), "status": res.status, "cost": float(res.cost),
            "wall_s": wall, "cpu_s": cpu, "fit_s": float(res.fit_s), "compile_s": float(res.compile_s),
            "passes": bool(abs(z[worst]) <= Z_LIMIT)}


def new_name(path: Path) -> Path:
    """``path``, or the first free name.1, name.2, ...: nothing is overwritten."""
    k = 1
    while path.exists():
        path = path.with_name(f"{path.stem.split('.')[0]}.{k}{path.suffix}")
        k += 1
    return path


def table(rows: list[dict]) -> str:
    lines = ["| set | what | truth | max \\|z\\| (parameter) | converged | wall / CPU [s] | within 3.5 SE |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        truth = next(k for k, v in TRUTHS.items() if v == r["truth"])
        lines.append(f"| {r['set']} | {r['what']} | {truth} | {r['max_abs_z']:.2f} ({r['worst']}) | "
                     f"{'yes' if r['converged'] else r['status']} | {r['wall_s']:.0f} / {r['cpu_s']:.0f} | "
                     f"{'yes' if r['passes'] else '**no**'} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--sets", default=",".join(s.name for s in SETS))
    ap.add_argument("--dt", type=float, default=None, help="the fit's step [s] (default: ieha fit's)")
    args = ap.parse_args(argv)
    names = [n.strip() for n in args.sets.split(",") if n.strip()]
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        ap.error(f"unknown set(s) {unknown}; the sets are {', '.join(BY_NAME)}")
    rows = []
    for k, n in enumerate(names):
        s = BY_NAME[n]
        print(f"stress suite: set {k + 1}/{len(names)}: {s.name}, {s.what} (truth {s.truth})", flush=True)
        row = run_set(s, args.out, args.dt, say=lambda line: None)
        path = new_name(args.out / s.name / "result.json")
        path.write_text(json.dumps(row, indent=1))
        print(f"stress suite: {s.name}: max |z| {row['max_abs_z']:.2f} ({row['worst']}), {row['status']}, "
              f"wall {row['wall_s']:.0f} s, CPU {row['cpu_s']:.0f} s; wrote {path}", flush=True)
        rows.append(row)
    print(table(rows))
    failed = [r["set"] for r in rows if not r["passes"]]
    print(f"stress suite: {len(rows) - len(failed)}/{len(rows)} sets within {Z_LIMIT} standard errors"
          + (f"; not: {', '.join(failed)}" if failed else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
