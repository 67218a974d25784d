"""The Levenberg-Marquardt core on the NIST StRD nonlinear regression suite (issue 23):
the project's `levenberg_marquardt`, scipy's MINPACK (`least_squares(method='lm')`) and
scipy's `'trf'`, side by side, from both certified starts of the 27 problems, on the same
exact Jacobians (`jax.jacfwd`), all with their default tolerances (the project's also
with `Tolerances.precise()` where it has it).

    PYTHONPATH=. python experiments/benchmarks/bench_optimize.py [--detail]

The residuals are divided by the certified residual SD, so that the project's standard
errors are the certified ones. Scored per run:

* digits: the StRD's log relative error, min over the parameters;
* SD: max over the parameters of |estimate - certified| / certified SD;
* solved: >= 4 digits, and "within 0.1 SD" (or >= 8 digits: Lanczos1's SDs are at
  round-off);
* false "converged": the solver says it converged (scipy: status > 0) while not within
  0.1 SD.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "..", "tests", "optimize"))
from nist_strd_problems import digits, load_all  # noqa: E402

from identification.optimize import Tolerances, levenberg_marquardt  # noqa: E402


def compiled(problem):
    """Jitted weighted residuals and their exact Jacobian (forward mode)."""
    s = problem.residual_sd
    f = jax.jit(lambda b: problem.residuals(b) / s)
    jac = jax.jit(jax.jacfwd(lambda b: problem.residuals(b) / s))
    return f, jac


def run_project(problem, start, f, jac, tol):
    res_jac = lambda u, sigma: (f(u), jac(u))  # noqa: E731
    out = levenberg_marquardt(None, res_jac, jnp.asarray(start), None, tol=tol)
    return dict(u=np.asarray(out.u), status=out.status, converged=out.status == "converged",
                iterations=out.iterations, njev=out.n_jacobians, nfev=out.n_evaluations)


def run_scipy(method):
    def run(problem, start, f, jac, tol):
        out = least_squares(lambda b: np.asarray(f(jnp.asarray(b))), np.asarray(start),
                            jac=lambda b: np.asarray(jac(jnp.asarray(b))), method=method)
        njev = out.njev if out.njev is not None else out.nfev
        return dict(u=out.x, status=str(out.status), converged=out.status > 0, iterations=njev,
                    njev=njev, nfev=out.nfev)
    return run


def score(problem, res):
    u = res["u"]
    d = digits(u, problem.certified)
    sd = np.abs(u - problem.certified) / problem.certified_sd
    near = bool(np.all((sd <= 0.1) | (d >= 8.0)))
    r = np.asarray(problem.residuals(jnp.asarray(u)))
    rss_digits = float(digits([r @ r], [problem.rss])[0])
    return dict(res, digits=float(d.min()), sd=float(sd.max()), near=near, solved=bool(d.min() >= 4) and near,
                false_conv=bool(res["converged"]) and not near, rss_digits=rss_digits)


def solvers():
    out = {"ieha LM": (run_project, Tolerances())}
    if hasattr(Tolerances, "precise"):
        out["ieha LM precise"] = (run_project, Tolerances.precise())
    out["MINPACK lm"] = (run_scipy("lm"), None)
    out["scipy trf"] = (run_scipy("trf"), None)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--detail", action="store_true", help="one line per run and solver")
    ap.add_argument("--only", nargs="*", default=None, help="problem names")
    args = ap.parse_args(argv)
    problems = [p for p in load_all() if args.only is None or p.name in args.only]
    table = {name: [] for name in solvers()}
    t0 = time.perf_counter()
    for p in problems:
        f, jac = compiled(p)
        for k, start in enumerate(p.starts, 1):
            for name, (run, tol) in solvers().items():
                res = score(p, run(p, start, f, jac, tol))
                table[name].append(res)
                if args.detail:
                    print(f"{p.name:9s} s{k} {name:16s} {res['status']:>10s} it {res['iterations']:5d} "
                          f"jac {res['njev']:5d} digits {res['digits']:5.1f} rss {res['rss_digits']:5.1f} "
                          f"SD {res['sd']:9.2e}{'  FALSE CONVERGED' if res['false_conv'] else ''}")
    n = len(problems) * 2
    print(f"\n{len(problems)} problems x 2 starts = {n} runs ({time.perf_counter() - t0:.0f} s)\n")
    print("| solver | solved (>=4 digits, within 0.1 SD) | >=4 digits | >=6 digits | within 0.1 SD "
          "| false \"converged\" | iterations (total) | Jacobians (total) | residual evaluations (total) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, rows in table.items():
        print(f"| {name} | {sum(r['solved'] for r in rows)}/{n} | {sum(r['digits'] >= 4 for r in rows)} "
              f"| {sum(r['digits'] >= 6 for r in rows)} | {sum(r['near'] for r in rows)} "
              f"| {sum(r['false_conv'] for r in rows)} | {sum(r['iterations'] for r in rows)} "
              f"| {sum(r['njev'] for r in rows)} | {sum(r['nfev'] for r in rows)} |")
    return table


if __name__ == "__main__":
    main()
