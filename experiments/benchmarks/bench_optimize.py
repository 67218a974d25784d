"""The Levenberg-Marquardt core on the NIST StRD nonlinear regression suite (issue 23):
the project's `levenberg_marquardt`, scipy's MINPACK (`least_squares(method='lm')`) and
scipy's `'trf'`, side by side, from both certified starts of the 27 problems, on the same
exact Jacobians (`jax.jacfwd`).

    PYTHONPATH=. python experiments/benchmarks/bench_optimize.py [--detail] [--variants]

* ieha LM: `Tolerances()`, the optimiser's defaults (the fit's stopping tests; no bound
  on a step, 1000 iterations); "precise": `Tolerances.precise()`;
* scipy: its default tolerances (xtol = ftol = gtol = 1e-8; 'lm' with MINPACK's
  scaling, the default x_scale='jac' of scipy >= 1.16), and "tight": all three 1e-15;
  both with max_nfev = 1000, the project's budget.
* ``--variants``: the alternatives measured for issue 23, patched into the project's
  optimiser: Nielsen's (1999) damping update instead of the trust region (same SVD model
  and stopping tests), geodesic acceleration (Transtrum & Sethna 2012) on the trust-region
  step, MINPACK's initial radius factor 100 instead of 1, and MINPACK's radius update
  after an accepted step instead of Nielsen's factor.

The residuals are divided by the certified residual SD, so that the project's standard
errors are the certified ones. Scored per run:

* digits: the StRD's log relative error, min over the parameters;
* SD: max over the parameters of |estimate - certified| / certified SD;
* "within 0.1 SD": on every parameter (or >= 8 digits: Lanczos1's SDs are at round-off);
* false "converged": the solver says it converged (scipy: status > 0) while not within
  0.1 SD;
* Jacobians: evaluations of the Jacobian (the project evaluates the residuals and the
  Jacobian in one pass at every trial point; geodesic acceleration adds one residual
  evaluation per iteration, counted here as one).
"""

from __future__ import annotations

import argparse
import math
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

import identification.fit.optimize as opt  # noqa: E402
from identification.fit.optimize import Tolerances, levenberg_marquardt  # noqa: E402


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


def run_scipy(method, tight=False):
    def run(problem, start, f, jac, tol):
        # The same budget as the project's (1000 iterations): scipy's default max_nfev
        # (100 n) stops Bennett5 and MGH17 from start 1 before they arrive.
        opts = dict(xtol=1e-15, ftol=1e-15, gtol=1e-15) if tight else {}
        opts["max_nfev"] = 1000
        out = least_squares(lambda b: np.asarray(f(jnp.asarray(b))), np.asarray(start),
                            jac=lambda b: np.asarray(jac(jnp.asarray(b))), method=method, **opts)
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


DEFAULT = Tolerances()
# Absent before issue 23: the script also runs on an older tree (PYTHONPATH=<its root>).
PRECISE = Tolerances.precise() if hasattr(Tolerances, "precise") else None


def solvers(variants=False):
    out = {"ieha LM": (run_project, DEFAULT)}
    if PRECISE is not None:
        out["ieha LM precise"] = (run_project, PRECISE)
    if variants:
        out["variant: Nielsen update"] = (patched(run_project, _nielsen), DEFAULT)
        out["variant: geodesic accel."] = (patched(run_project, _geodesic), DEFAULT)
        out["variant: radius factor 100"] = (patched(run_project, _factor_100), DEFAULT)
        out["variant: MINPACK radius update"] = (patched(run_project, _minpack_update), DEFAULT)
        out["variant: no crawl Hessian"] = (patched(run_project, _no_crawl_hessian), DEFAULT)
    out["MINPACK lm"] = (run_scipy("lm"), None)
    out["MINPACK lm tight"] = (run_scipy("lm", True), None)
    out["scipy trf"] = (run_scipy("trf"), None)
    out["scipy trf tight"] = (run_scipy("trf", True), None)
    return out


# --- the variants measured (patched into identification.fit.optimize for one run) ----------

def patched(run, patch):
    def wrapped(*args):
        saved = {k: getattr(opt, k) for k in ("_damped_step", "_update", "_stalled", "_trial", "RADIUS_FACTOR")}
        crawl_steps = opt.curvature.CRAWL_STEPS
        patch()
        try:
            return run(*args)
        finally:
            for k, v in saved.items():
                setattr(opt, k, v)
            opt.curvature.CRAWL_STEPS = crawl_steps
    return wrapped


def _no_crawl_hessian():
    """Gauss-Newton steps throughout: the Hessian never formed after a crawl (`curvature`)."""
    opt.curvature.CRAWL_STEPS = 10 ** 9


def _factor_100():
    opt.RADIUS_FACTOR = 100.0


def _minpack_update():
    """MINPACK's lmder radius update throughout (Moré 1978): x2 the step only above
    rho = 3/4 or after a Gauss-Newton step, kept between 1/4 and 3/4, shrunk below."""
    update0 = opt._update

    def update(res_jac_fn, state, trial, radius, n_jac, sigma):
        new = update0(res_jac_fn, state, trial, radius, n_jac, sigma)
        if not trial.rho > opt.ACCEPT_RHO:
            return new
        pnorm = float(np.linalg.norm(trial.step * state.scaling))
        if state.reduction == math.inf and state.n_evaluations <= 1:
            radius = min(radius, pnorm)
        if trial.rho <= 0.25:
            radius = 0.5 * min(radius, 10.0 * pnorm)
        elif trial.damping == 0.0 or trial.rho > 0.75:
            radius = 2.0 * pnorm
        return new._replace(radius=radius)

    opt._update = update


def _nielsen():
    """Nielsen's update of lambda (x max(1/3, 1 - (2 rho - 1)^3) after a success, x nu,
    nu doubling, after a failure; lambda raised x4 until max_step holds), on the same SVD
    model and stopping tests; the state's radius field carries nu."""
    def damped_step(model, state, max_step):
        lam = state.damping if state.damping > 0 else 1e-3
        for _ in range(60):
            step = opt._scaled_step(model, lam) / state.scaling
            if float(np.max(np.abs(step))) <= max_step:
                break
            lam *= 4.0
        return step, lam, state.radius

    def update(res_jac_fn, state, trial, radius, n_jac, sigma):
        nu = state.radius if state.n_evaluations > 1 and state.radius < 1e300 else 2.0
        state = state._replace(n_evaluations=state.n_evaluations + 1, n_jacobians=n_jac)
        if not (math.isfinite(trial.cost) and trial.rho > 0):
            return state._replace(damping=trial.damping * nu, radius=2.0 * nu)
        lam = trial.damping * max(1.0 / 3.0, 1.0 - (2.0 * trial.rho - 1.0) ** 3)
        return state._replace(u=trial.u, r=trial.r, J=trial.J, cost=trial.cost, damping=lam, radius=2.0,
                              reduction=state.cost - trial.cost)

    def stalled(state, model, step, tol, accepted=False):
        small = np.linalg.norm(step) < tol.xtol * (float(np.linalg.norm(state.u)) + tol.xtol)
        return "stalled" if small or state.damping > 1e30 else None

    opt._damped_step, opt._update, opt._stalled = damped_step, update, stalled


def _geodesic():
    """The trust-region step v plus half the geodesic acceleration a = -(J^T J +
    lambda D^2)^-1 J^T r_vv, r_vv by finite differences along v (h = 0.1), where
    2 ||D a|| / ||D v|| <= 0.75 (Transtrum & Sethna 2012)."""
    trial0 = opt._trial

    def trial(res_fn, res_jac_fn, state, model, step, lam, sigma):
        h = 0.1
        r_h = np.asarray(res_jac_fn(jnp.asarray(state.u + h * step), sigma)[0])
        if np.all(np.isfinite(r_h)):
            rvv = (2.0 / h) * ((r_h - state.r) / h - state.J @ step)
            U, S, Vt = np.linalg.svd(state.J / state.scaling, full_matrices=False)
            k = model.rank
            cv = U[:, :k].T @ rvv
            w = -S[:k] * cv / (S[:k] ** 2 + lam) if lam > 0 else -cv / S[:k]
            a = (Vt[:k].T @ w) / state.scaling
            vn = np.linalg.norm(step * state.scaling)
            if vn > 0 and 2.0 * np.linalg.norm(a * state.scaling) / vn <= 0.75:
                step = step + 0.5 * a
        out, n_jac = trial0(res_fn, res_jac_fn, state, model, step, lam, sigma)
        return out, n_jac + 1

    opt._trial = trial


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--detail", action="store_true", help="one line per run and solver")
    ap.add_argument("--only", nargs="*", default=None, help="problem names")
    ap.add_argument("--variants", action="store_true", help="also the alternatives measured for issue 23")
    args = ap.parse_args(argv)
    problems = [p for p in load_all() if args.only is None or p.name in args.only]
    table = {name: [] for name in solvers(args.variants)}
    t0 = time.perf_counter()
    for p in problems:
        f, jac = compiled(p)
        for k, start in enumerate(p.starts, 1):
            for name, (run, tol) in solvers(args.variants).items():
                res = score(p, run(p, start, f, jac, tol))
                table[name].append(res)
                if args.detail:
                    print(f"{p.name:9s} s{k} {name:16s} {res['status']:>10s} it {res['iterations']:5d} "
                          f"jac {res['njev']:5d} digits {res['digits']:5.1f} rss {res['rss_digits']:5.1f} "
                          f"SD {res['sd']:9.2e}{'  FALSE CONVERGED' if res['false_conv'] else ''}")
    n = len(problems) * 2
    print(f"\n{len(problems)} problems x 2 starts = {n} runs ({time.perf_counter() - t0:.0f} s)\n")
    print("| solver | within 0.1 SD | >= 4 digits | >= 6 digits | certified RSS to 6 digits "
          "| false \"converged\" | iterations (total) | Jacobians (total) | Jacobians (median) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, rows in table.items():
        print(f"| {name} | {sum(r['near'] for r in rows)}/{n} | {sum(r['digits'] >= 4 for r in rows)} "
              f"| {sum(r['digits'] >= 6 for r in rows)} | {sum(r['rss_digits'] >= 6 for r in rows)} "
              f"| {sum(r['false_conv'] for r in rows)} | {sum(r['iterations'] for r in rows)} "
              f"| {sum(r['njev'] for r in rows)} | {np.median([r['njev'] for r in rows]):.0f} |")
    return table


if __name__ == "__main__":
    main()
