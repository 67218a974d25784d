"""A fit as picklable executor tasks: what a worker process needs to rebuild a fit's
problem and run on it (issue 14).

Multi-start (`StartTask`, `run_start`), profile points (`uncertainty.profile`) and model
variants (`uncertainty.comparison`) are independent fits. A task carries a `ProblemSpec`
or a `FitSpec` (the datasets and fit options), and the worker rebuilds the problem from
it and compiles the residuals with their exact Jacobian once (`prepared`:
`engine.worker_cache` as `setup.compile_residuals`' cache), then serves every task of
that fit with the same compiled function.

One compiled function for every point and variant: a held coordinate is not a new
problem. The refit evaluates the full ``(r, J)(u, sigma)`` with ``u[i]`` set to the
held value and drops column i of J (`refit_holding`), so Levenberg-Marquardt moves
only the other coordinates. ``u`` may be longer than ``problem.free`` (nuisance
coordinates after the physical ones); only the named physical coordinate is held.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import pickle
from typing import Any, Callable, Sequence

import jax.numpy as jnp
import numpy as np

from ieha_jax import Params

from ..engine import worker_cache
from . import setup as fit_setup
from .optimize import FIT_TOLERANCES, Tolerances, levenberg_marquardt

KEPT_PROBLEMS = 4
"""Rebuilt problems a worker keeps (their compiled programs stay in the compile cache)."""

Progress = Callable[[str], None]


@dataclasses.dataclass(frozen=True)
class ProblemSpec:
    """What a worker needs to rebuild a fit's problem (picklable): the datasets, the free
    set, every other parameter's value, the step, the method and the further
    `setup.build_setup` keywords. The one builder of the problems of profiles, model
    variants (through `FitSpec`) and multi-start (`StartTask`)."""

    datasets: tuple
    free: tuple[str, ...]
    base: tuple[tuple[str, float], ...]
    """Every parameter's value outside the free set (SI), as (name, value) pairs, and
    ("mechanisms", the active variants) where any is active."""
    dt: float
    method: str = "lm"
    options: tuple[tuple[str, Any], ...] = ()
    """Further `setup.build_setup` keywords of the fit (offsets, initial states)."""

    @classmethod
    def of(cls, problem, dt: float, *, method: str = "lm", options: Sequence[tuple[str, Any]] = (),
           datasets: Sequence | None = None) -> "ProblemSpec":
        """The spec of a `FitProblem` (its experiments' datasets unless given)."""
        data = tuple(datasets) if datasets is not None else tuple(e.dataset for e in problem.experiments)
        base = tuple((k, float(np.asarray(v))) for k, v in problem.base.as_dict().items())
        if problem.base.mechanisms:  # the static choice of MODEL.md section 6 travels with the values
            base = (*base, ("mechanisms", problem.base.mechanisms))
        return cls(data, tuple(problem.free), base, float(dt), method, tuple(options))

    def build_setup(self):
        """The `setup.FitSetup` of the spec, noise levels to be estimated (the tasks
        carry the noise levels and tolerances they run with)."""
        return fit_setup.build_setup(list(self.datasets), free=self.free, fixed=None, sigma=None,
                                   method=self.method, dt=self.dt, base=Params().replace(**dict(self.base)),
                                   tol=FIT_TOLERANCES, **dict(self.options))

    @property
    def token(self) -> str:
        """A digest of the spec: the key of the worker's prepared problem."""
        return hashlib.sha256(pickle.dumps(self, protocol=4)).hexdigest()


@dataclasses.dataclass(frozen=True)
class FitSpec:
    """What a worker needs to rebuild a fit's problem and start from its optimum (picklable)."""

    datasets: tuple
    free: tuple[str, ...]
    base: tuple[tuple[str, float], ...]
    """Every parameter's value outside the free set (SI), as (name, value) pairs."""
    sigma: tuple[tuple[str, float], ...]
    """The fit's final noise levels (SI): held by the profile, the start of the variants."""
    estimated: tuple[str, ...]
    """Channels whose noise the fit estimated (re-estimated by the variants)."""
    dt: float
    u_hat: tuple[float, ...]
    cost_hat: float
    se_u: tuple[float, ...]
    """Standard errors of the coordinates (covariance diagonal; inf where undetermined)."""
    options: tuple[tuple[str, Any], ...] = ()
    """Further `setup.build_setup` keywords of the fit (offsets, initial states)."""
    tol: Tolerances = FIT_TOLERANCES

    @classmethod
    def of(cls, result, datasets: Sequence | None = None, tol: Tolerances = FIT_TOLERANCES) -> "FitSpec":
        """The spec of a `FitResult` (its datasets unless given); `ValueError` for a fit
        these analyses cannot redo (a robust loss: its cost is not a likelihood ratio's)."""
        if getattr(result, "loss", "l2") != "l2":
            raise ValueError("profiles and model comparison need the l2 loss (--loss l2): a robust loss's "
                             "cost is not -2 log L")
        problem = result.problem
        options: list[tuple[str, Any]] = []
        channels = tuple(sorted({o.channel for o in getattr(result, "offsets", ())}))
        if channels:
            options.append(("offsets", channels))
        if getattr(result, "initial_state", "rest") != "rest":
            options.append(("initial_state", result.initial_state))
        elif not any(b.phase_only for b in problem.initial):
            options.append(("phase", "zero"))  # fitted with theta(0) = 0 (or no trace to phase)
        if result.problem.lags:  # the same sensors: a fitted lag is refitted, a held one held
            options.append(("sensor_lags", tuple(dataclasses.replace(g, start_s=None) for g in result.problem.lags)))
        ps = ProblemSpec.of(problem, float(result.dt), options=options, datasets=datasets)
        cov = np.asarray(result.uncertainty.cov_u, dtype=float)
        se = np.full(len(result.u), np.inf)
        d = np.sqrt(np.abs(np.diag(cov))) if cov.size else np.zeros(0)
        se[:len(d)] = d
        return cls(ps.datasets, ps.free, ps.base, tuple((c, float(v)) for c, v in result.sigma.items()),
                   tuple(c for c in problem.channels if c not in result.sigma_given), ps.dt,
                   tuple(float(x) for x in np.asarray(result.u)), float(result.cost), tuple(float(x) for x in se),
                   ps.options, tol)

    @property
    def problem_spec(self) -> ProblemSpec:
        """The problem alone (Levenberg-Marquardt: the refits need the exact Jacobian)."""
        return ProblemSpec(self.datasets, self.free, self.base, self.dt, "lm", self.options)

    @property
    def token(self) -> str:
        """A digest of the problem: the key of the worker's prepared problem."""
        return self.problem_spec.token


@dataclasses.dataclass(frozen=True)
class Prepared:
    """A worker's rebuilt problem: the setup, its compiled residual functions and the
    (r, J)(u, sigma vector) of the optimisers here (through the setup's residual model)."""

    setup: Any
    residuals_and_jacobian: Callable | None
    compiled: Any = None
    """The `setup.CompiledResiduals` (what `setup.run_optimiser` takes)."""

    def sigma_vector(self, sigma: dict[str, float]):
        return self.setup.sigma_vector(sigma)


def prepared(spec: FitSpec | ProblemSpec) -> Prepared:
    """The problem of ``spec``, compiled once per worker process (`engine.worker_cache`):
    a profile, the model variants and the starts of one problem share the program."""
    problem = spec.problem_spec if isinstance(spec, FitSpec) else spec
    cache = worker_cache()
    kept = cache.setdefault("fit.tasks", {})
    key = problem.token
    if key not in kept:
        setup = problem.build_setup()
        compiled = fit_setup.compile_residuals(setup, cache, lambda s: None)
        res_jac = compiled.residuals_and_jacobian
        if setup.model.active and res_jac is not None:
            res_jac = setup.model.wrap(res_jac)
        while len(kept) >= KEPT_PROBLEMS:  # a long-lived worker serves many fits: keep the latest
            kept.pop(next(iter(kept)))
        kept[key] = Prepared(setup, res_jac, compiled)
    return kept[key]


# --- multi-start -----------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class StartTask:
    """One start of a multi-start's first fit: the problem, the start point, the noise
    levels and tolerances of the first fit (`setup.first_fit`)."""

    problem: ProblemSpec
    index: int
    start: tuple[float, ...]
    sigma: tuple[tuple[str, float], ...]
    tol: Tolerances


def start_tasks(setup, points: Sequence, datasets: Sequence | None = None) -> list[StartTask]:
    """The starts of ``setup``'s first fit from ``points`` as executor tasks."""
    spec = ProblemSpec.of(setup.problem, setup.dt, method=setup.method, datasets=datasets)
    sigma = tuple((c, float(v)) for c, v in setup.sigma_start.items())
    return [StartTask(spec, k, tuple(float(x) for x in np.asarray(u)), sigma, setup.tol_first)
            for k, u in enumerate(points)]


def run_start(task: StartTask):
    """An executor task: the first fit's optimiser from one start (the `setup.run_optimiser` run of
    the serial multi-start, on the worker's compiled problem). Returns its `OptimResult`;
    the iterations are in its history (a worker has no callback to the caller)."""
    p = prepared(task.problem)
    return fit_setup.run_optimiser(p.setup, p.compiled, None, np.asarray(task.start, dtype=float), dict(task.sigma),
                             task.index, tol=task.tol)


def refit_holding(res_jac: Callable, sigma_vec, u_start, held: dict[int, float], tol: Tolerances,
                  initial: tuple | None = None, reweigh_rtol: float | None = None,
                  row_groups=None, carried=None):
    """Levenberg-Marquardt on the coordinates not in ``held`` ({index: value}), the held
    ones fixed: the full (r, J) with J's held columns dropped. Returns (full u, result).
    ``reweigh_rtol``, ``row_groups``, ``carried``: as `optimize.levenberg_marquardt`'s (the
    carried parts of the same held set's last run)."""
    u_base = np.array(u_start, dtype=float)
    for i, v in held.items():
        u_base[i] = v
    keep = np.array([k for k in range(u_base.size) if k not in held], dtype=int)

    def reduced(v, s):
        u = u_base.copy()
        u[keep] = np.asarray(v, dtype=float)
        r, J = res_jac(jnp.asarray(u), s)
        return np.asarray(r), np.asarray(J)[:, keep]

    if keep.size == 0:  # nothing left to fit: the cost at the held point
        r, _ = reduced(np.zeros(0), sigma_vec)
        ok = bool(np.all(np.isfinite(r)))
        out = _Evaluated(0.5 * float(r @ r) if ok else math.nan, ok, "converged" if ok else "nan", r)
        return u_base, out
    out = levenberg_marquardt(None, reduced, u_base[keep], sigma_vec, tol=tol, initial=initial,
                              reweigh_rtol=reweigh_rtol, row_groups=row_groups, carried=carried)
    u = u_base.copy()
    u[keep] = np.asarray(out.u, dtype=float)
    return u, out


@dataclasses.dataclass(frozen=True)
class _Evaluated:
    cost: float
    converged: bool
    status: str
    r: np.ndarray
    J: np.ndarray | None = None
    iterations: int = 0
    curvature: None = None  # no optimiser ran: no Hessian's correction to carry
