"""Issue 39's "Done when": `ieha design` within the bench's |E| limit, never worse than a standard test.

    python experiments/design_limit_study.py --out DIR [--prior P.json | --prior defaults]
                                             [--fine-angles 256] [-- ieha design options ...]

Runs ``ieha design`` as the command does (its parser, its defaults, the two steady curves of
data/ as ``--with`` files; any option after ``--`` passed on), keeps the study in memory and
checks what the issue asks:

* the handed-back test's mean score (what the descent minimises: the mean over the prior at
  angle 0 and the descent's draws) is at most the best reference's;
* every candidate's peak |E| over the design's judged angles (32) and over ``--fine-angles``
  (256, so that the peaks between the 32 are seen: the margin) is within ``--e-max-mm``;
* the winner's name, and the gain in words.

It writes DIR/design/ (the command's files) and DIR/limit_study.json, and prints a summary.
``-- --limit-route restore`` runs the descent steered by the penalty alone, its result
restored at the end, instead of every step projected onto the limit (the default).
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

STEADY = [str(ROOT / "data" / "flow_vs_speed.csv"), str(ROOT / "data" / "flow_vs_pressure.csv")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--prior", default="defaults", help="a fit's params.json, or 'defaults' (MODEL.md)")
    ap.add_argument("--fine-angles", type=int, default=256)
    ap.add_argument("rest", nargs=argparse.REMAINDER)
    a = ap.parse_args(argv)
    from identification.cli import design as cli_design
    from identification.cli.main import _use_compilation_cache
    from identification.design import run_design
    from identification.design.eccentricity import check_limit, make_eccentricity_function
    from identification.report.design import write_design

    _use_compilation_cache(jax)
    out = Path(a.out)
    rest = [r for r in a.rest if r != "--"]
    parser = argparse.ArgumentParser(prog="ieha")
    cli_design.add_parser(parser.add_subparsers())
    args = parser.parse_args(["design", "--out", str(out / "design"), "--overwrite", "--with", *STEADY, *rest]
                             + ([] if a.prior == "defaults" else ["--params", a.prior]))
    problem, limits, cov, sources = cli_design.build_problem(args)
    settings = cli_design.descent_settings(args)
    t0 = time.perf_counter()
    study = run_design(problem, limits, settings, covariance=cov, robustness_draws=args.robust if cov else 0,
                       progress=lambda s: print("  ", s, file=sys.stderr, flush=True))
    wall = time.perf_counter() - t0
    write_design(out / "design", study, command=["experiments/design_limit_study.py", *sys.argv[1:]],
                 with_files=args.with_files, sigma_source=sources)
    cli_design._print_table(study)
    ecc_fn = make_eccentricity_function(problem, dt=settings.dt)
    rows = []
    for c in study.candidates:
        fine = check_limit(problem, c.x, c.fc, ecc_fn, n_angles=a.fine_angles, level=c.level)
        rows.append({**c.as_dict(), "peak_fine_mm": 1e3 * fine.peak,
                     "excess_fine_over_grid_um": 1e6 * (fine.peak - (c.limit.peak if c.limit else fine.peak))})
    ref_best = min((r for r in rows if r["kind"] == "reference" and r["admissible"]), key=lambda r: r["mean_score"])
    chosen = next(r for r in rows if r["label"] == study.chosen.label)
    summary = {"prior": a.prior, "project": settings.project, "wall_s": wall, "e_max_mm": 1e3 * problem.e_max,
               "winner": study.chosen.label, "winner_kind": study.chosen.kind, "sentence": study.gain["sentence"],
               "ratio": study.gain.get("ratio"), "duration_factor": study.gain.get("duration_factor"),
               "handed_back_mean_score": chosen["mean_score"], "best_reference": ref_best["label"],
               "best_reference_mean_score": ref_best["mean_score"],
               "never_worse": chosen["mean_score"] <= ref_best["mean_score"],
               "every_peak_within_limit_fine": all(r["peak_fine_mm"] <= 1e3 * problem.e_max for r in rows
                                                   if r["admissible"]),
               "candidates": rows, "descent_history": list(study.design.starts[study.design.best_start].history)}
    (out / "limit_study.json").write_text(json.dumps(summary, indent=1, default=float))
    print(f"prior {a.prior}: {wall:.0f} s; winner {summary['winner']} ({summary['winner_kind']}); mean score "
          f"{chosen['mean_score']:.4f} against the best reference's {ref_best['mean_score']:.4f} "
          f"({ref_best['label']}); never worse: {summary['never_worse']}")
    for r in rows:
        print(f"  {r['label'][:50]:<50} level {r['x_level']:.3g}  peak 32: {r['limit']['peak_abs_e_mm']:.4f} mm, "
              f"{a.fine_angles}: {r['peak_fine_mm']:.4f} mm (+{r['excess_fine_over_grid_um']:.2f} um)  "
              f"mean score {r['mean_score']:.4f}  largest rel. stderr {100 * r['mean_largest_rel_stderr']:.3g} %")
    print(study.gain["sentence"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
