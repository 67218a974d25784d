"""Profile likelihoods and model comparison of a fit, run as executor tasks (issue 14).

`profile_fit` profiles fitted parameters (the walk of `identification.profile`) and
`compare_mechanisms` re-fits without each loss mechanism (the statistics of
`identification.compare`). Every profile side ("chain": a parameter and a direction)
and every reduced model is an independent task for an `engine.Executor`: a task
carries a `FitSpec` (the datasets and fit options, picklable), and the worker
rebuilds the problem from it and compiles the residuals with their exact Jacobian
once (`engine.worker_cache` as `fitting.compile_residuals`' cache), then serves every
task of that fit with the same compiled function.

One compiled function for every point and variant: a held coordinate is not a new
problem. The refit evaluates the full ``(r, J)(u, sigma)`` with ``u[i]`` set to the
held value and drops column i of J (`refit_holding`), so Levenberg-Marquardt moves
only the other coordinates. ``u`` may be longer than ``problem.free`` (nuisance
coordinates after the physical ones); only the named physical coordinate is held.

Noise levels. The profile holds them at the fit's final estimates (`profile` module
docstring: the statistic is then the weighted least-squares one of the Wald interval,
so the two agree where the likelihood is quadratic; re-estimating would move Delta by
O(p/N)); tests/test_profiling.py checks the resulting coverage over noise seeds. The
reduced models of the comparison re-estimate the noise of the estimated channels
(sigma_c^2 = RSS_c / N_c rounds, as `fitting.noise_rounds`), and the likelihood ratio
uses -2 log L with the noise profiled out (`compare.minus_two_log_l`).

Removing a mechanism. A log-fitted parameter cannot be 0, so its coordinate is held at
log(`VANISHING_FACTOR` x fitted value). In MODEL.md every loss parameter enters as an
additive term: K_leak P_v in the delivered flow Q, omega_c^2 beside omega^2 in
eta_fill's denominator, F_C tanh(v / v_eps) and b_v v in the payload's force balance,
b_e dE in the barrel's. At 1e-30 of its fitted size such a term is 14 orders of
magnitude below the float64 resolution (2.2e-16) of the terms it is added to, so the
sums round to the values with the parameter at 0: the reduced model is the model
without the mechanism, evaluated by the same compiled function.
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

from . import compare as cmp
from . import profile as prof
from .engine import Executor, SerialExecutor, worker_cache
from .objective import search_bounds, sigma_from_residuals
from .optimize import Tolerances, levenberg_marquardt

LOSS_MECHANISMS = ("K_leak", "omega_c", "F_C", "b_v", "b_e")
"""The loss parameters whose mechanism `compare_mechanisms` removes (MODEL.md)."""
VANISHING_FACTOR = 1e-30
"""A removed mechanism's parameter, as a fraction of its fitted value (module docstring)."""
NOISE_RTOL = 0.01
"""The reduced models' noise re-estimation has settled when no sigma moves by more (as
`fitting.SIGMA_RTOL`)."""
MAX_NOISE_ROUNDS = 4
KEPT_PROBLEMS = 4
"""Rebuilt problems a worker keeps (their compiled programs stay in the compile cache)."""

Progress = Callable[[str], None]


@dataclasses.dataclass(frozen=True)
class ProblemSpec:
    """What a worker needs to rebuild a fit's problem (picklable): the datasets, the free
    set, every other parameter's value, the step, the method and the further
    `fitting.build_setup` keywords. The one builder of the problems of profiles, model
    variants (through `FitSpec`) and multi-start (`StartTask`)."""

    datasets: tuple
    free: tuple[str, ...]
    base: tuple[tuple[str, float], ...]
    """Every parameter's value outside the free set (SI), as (name, value) pairs."""
    dt: float
    method: str = "lm"
    options: tuple[tuple[str, Any], ...] = ()
    """Further `fitting.build_setup` keywords of the fit (offsets, initial states)."""

    @classmethod
    def of(cls, problem, dt: float, *, method: str = "lm", options: Sequence[tuple[str, Any]] = (),
           datasets: Sequence | None = None) -> "ProblemSpec":
        """The spec of a `FitProblem` (its experiments' datasets unless given)."""
        data = tuple(datasets) if datasets is not None else tuple(e.dataset for e in problem.experiments)
        base = tuple((k, float(np.asarray(v))) for k, v in problem.base.as_dict().items())
        return cls(data, tuple(problem.free), base, float(dt), method, tuple(options))

    def build_setup(self):
        """The `fitting.FitSetup` of the spec, noise levels to be estimated (the tasks
        carry the noise levels and tolerances they run with)."""
        from . import fitting

        return fitting.build_setup(list(self.datasets), free=self.free, fixed=None, sigma=None,
                                   method=self.method, dt=self.dt, base=Params().replace(**dict(self.base)),
                                   tol=Tolerances(), **dict(self.options))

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
    """Further `fitting.build_setup` keywords of the fit (offsets, initial states)."""
    tol: Tolerances = Tolerances()

    @classmethod
    def of(cls, result, datasets: Sequence | None = None, tol: Tolerances = Tolerances()) -> "FitSpec":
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
    """The `fitting.CompiledResiduals` (what `fitting`'s optimiser runs take)."""

    def sigma_vector(self, sigma: dict[str, float]):
        return self.setup.sigma_vector(sigma)


def prepared(spec: FitSpec | ProblemSpec) -> Prepared:
    """The problem of ``spec``, compiled once per worker process (`engine.worker_cache`):
    a profile, the model variants and the starts of one problem share the program."""
    from . import fitting

    problem = spec.problem_spec if isinstance(spec, FitSpec) else spec
    cache = worker_cache()
    kept = cache.setdefault("profiling", {})
    key = problem.token
    if key not in kept:
        setup = problem.build_setup()
        compiled = fitting.compile_residuals(setup, cache, lambda s: None)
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
    levels and tolerances of the first fit (`fitting.first_fit`)."""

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
    """An executor task: the first fit's optimiser from one start (the `fitting` run of
    the serial multi-start, on the worker's compiled problem). Returns its `OptimResult`;
    the iterations are in its history (a worker has no callback to the caller)."""
    from . import fitting

    p = prepared(task.problem)
    return fitting._optimise(p.setup, p.compiled, None, np.asarray(task.start, dtype=float), dict(task.sigma),
                             task.index, tol=task.tol)


def refit_holding(res_jac: Callable, sigma_vec, u_start, held: dict[int, float], tol: Tolerances,
                  initial: tuple | None = None):
    """Levenberg-Marquardt on the coordinates not in ``held`` ({index: value}), the held
    ones fixed: the full (r, J) with J's held columns dropped. Returns (full u, result)."""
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
    out = levenberg_marquardt(None, reduced, u_base[keep], sigma_vec, tol=tol, initial=initial)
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


# --- profiles --------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class ChainTask:
    """One side of one parameter's profile."""

    spec: FitSpec
    name: str
    direction: int
    settings: prof.ProfileSettings


def coordinate_bounds(transform, name: str, x_hat: float) -> tuple[float, float]:
    """`objective.search_bounds` of a parameter in its fitted coordinate, widened to
    include the optimum."""
    lo, hi = (float(transform.to_coord(v)) for v in search_bounds(name))
    lo, hi = sorted((lo, hi))
    return min(lo, x_hat), max(hi, x_hat)


def walk_chain(task: ChainTask) -> prof.ProfileSide:
    """An executor task: the walk of one side of a profile (`profile.walk`)."""
    spec = task.spec
    p = prepared(spec)
    s = p.sigma_vector(dict(spec.sigma))
    i = spec.free.index(task.name)

    def refit(index, value, u_start):
        u, out = refit_holding(p.residuals_and_jacobian, s, u_start, {index: value}, spec.tol)
        return u, float(out.cost), out.status != "nan"

    x_hat = spec.u_hat[i]
    bounds = coordinate_bounds(p.setup.problem.transforms[task.name], task.name, x_hat)
    bound = bounds[0] if task.direction < 0 else bounds[1]
    return prof.walk(refit, np.asarray(spec.u_hat), spec.cost_hat, i, task.direction, spec.se_u[i], bound,
                     task.settings)


def chain_tasks(spec: FitSpec, names: Sequence[str], settings: prof.ProfileSettings) -> list[ChainTask]:
    return [ChainTask(spec, n, d, settings) for n in names for d in (-1, 1)]


def assemble_profiles(spec: FitSpec, tasks: Sequence[ChainTask], sides: Sequence[prof.ProfileSide],
                      settings: prof.ProfileSettings) -> dict[str, prof.Profile]:
    by_name: dict[str, list] = {}
    for t, side in zip(tasks, sides):
        by_name.setdefault(t.name, []).append(side)
    out = {}
    for n, pair in by_name.items():
        i = spec.free.index(n)
        out[n] = prof.assemble(n, i, spec.u_hat[i], tuple(pair), settings)
    return out


def check_names(result, names: Sequence[str] | None) -> tuple[str, ...]:
    """The parameters to profile (None or "all": every free one); `ValueError` for a name
    that is not free."""
    free = tuple(result.problem.free)
    if names is None or list(names) == ["all"]:
        return free
    bad = [n for n in names if n not in free]
    if bad:
        raise ValueError(f"cannot profile {', '.join(bad)}: not free in this fit; the free parameters are "
                         f"{', '.join(free)}")
    return tuple(dict.fromkeys(names))


def profile_fit(result, names: Sequence[str] | None = None, *, datasets: Sequence | None = None,
                executor: Executor | None = None, settings: prof.ProfileSettings = prof.ProfileSettings(),
                progress: Progress | None = None) -> dict[str, prof.Profile]:
    """The profile likelihood of each named free parameter of a fit (all by default).

    Each side of each profile is one task of ``executor`` (default: serial, here); the
    noise levels are held at the fit's (module docstring). Returns {name: Profile}.
    """
    names = check_names(result, names)
    spec = FitSpec.of(result, datasets)
    tasks = chain_tasks(spec, names, settings)
    say = progress or (lambda s: None)
    ex = executor or SerialExecutor()
    say(f"profiling {', '.join(names)}: {len(tasks)} chains on {ex.name} ({ex.workers} worker(s))")
    sides = ex.map(walk_chain, tasks)
    profiles = assemble_profiles(spec, tasks, sides, settings)
    for p in profiles.values():
        say(profile_line(result, p))
    return profiles


def profile_values(result, p: prof.Profile) -> tuple[float | None, float | None]:
    """The profile interval in parameter values (sorted; None for an open side)."""
    t = result.problem.transforms[p.name]
    ends = [None if c is None else float(t.to_value(c)) for c in p.ci_coords]
    if ends[0] is not None and ends[1] is not None:
        ends = sorted(ends)
    return ends[0], ends[1]


def profile_line(result, p: prof.Profile) -> str:
    lo, hi = profile_values(result, p)
    f = (lambda v: "open" if v is None else f"{v:.4g}")  # noqa: E731
    return (f"profile {p.name}: [{f(lo)}, {f(hi)}], {p.identifiability} ({p.fits} fits; sides "
            f"{p.sides[0].reason}/{p.sides[1].reason})")


# --- model comparison ------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class VariantTask:
    """The reduced model without one mechanism."""

    spec: FitSpec
    name: str


@dataclasses.dataclass(frozen=True)
class VariantFit:
    name: str
    m2ll_full: float
    m2ll_reduced: float
    n_samples: int
    u: np.ndarray
    converged: bool
    noise_rounds: int


def vanishing_coordinate(transform, x_hat: float) -> float:
    """The coordinate at which a parameter's mechanism vanishes (module docstring)."""
    if transform.kind == "log":
        return x_hat + math.log(VANISHING_FACTOR)
    if transform.kind == "identity":
        return 0.0
    raise ValueError(f"a {transform.kind}-fitted parameter has no mechanism to remove")


def _raw_residuals(problem, r: np.ndarray, sigma: dict[str, float]) -> dict[str, np.ndarray]:
    """Unweighted residuals per channel (SI)."""
    acc: dict[str, list] = {c: [] for c in problem.channels}
    for _, c, sl in problem.blocks():
        acc[c].append(np.asarray(r[sl]) * sigma[c])
    return {c: np.concatenate(v) for c, v in acc.items()}


def fit_variant(task: VariantTask) -> VariantFit:
    """An executor task: the reduced model without ``task.name``'s mechanism, with the
    estimated channels' noise re-estimated, and both models' -2 log L."""
    spec = task.spec
    p = prepared(spec)
    problem = p.setup.problem
    sigma = dict(spec.sigma)
    i = spec.free.index(task.name)
    held = {i: vanishing_coordinate(problem.transforms[task.name], spec.u_hat[i])}
    r_full, _ = p.residuals_and_jacobian(jnp.asarray(spec.u_hat), p.sigma_vector(sigma))
    m2ll_full = cmp.minus_two_log_l(_raw_residuals(problem, np.asarray(r_full), sigma), sigma, spec.estimated)
    u, initial, rounds, out = np.asarray(spec.u_hat), None, 0, None
    n_fitted = len(spec.u_hat) - 1
    for rounds in range(1, MAX_NOISE_ROUNDS + 1):
        u, out = refit_holding(p.residuals_and_jacobian, p.sigma_vector(sigma), u, held, spec.tol, initial)
        if not spec.estimated or out.status == "nan" or rounds == MAX_NOISE_ROUNDS:
            break
        new = sigma_from_residuals(problem, _raw_residuals(problem, np.asarray(out.r), sigma), n_fitted)
        if max(abs(new[c] / sigma[c] - 1.0) for c in spec.estimated) < NOISE_RTOL:
            break
        new = {**sigma, **{c: new[c] for c in spec.estimated}}
        # r and J are linear in 1 / sigma: the next round starts from them reweighted.
        ratio = problem.residual_scale(sigma) / problem.residual_scale(new)
        initial = None if out.J is None else (np.asarray(out.r) * ratio, np.asarray(out.J) * ratio[:, None])
        sigma = new
    # -2 log L of the raw residuals: independent of the sigma that weighted the last fit.
    if out.status == "nan":
        m2ll_red = math.inf
    else:
        m2ll_red = cmp.minus_two_log_l(_raw_residuals(problem, np.asarray(out.r), sigma), sigma, spec.estimated)
    n = int(np.asarray(r_full).size)
    return VariantFit(task.name, float(m2ll_full), float(m2ll_red), n, u, bool(out.converged), rounds)


def mechanisms_of(result, names: Sequence[str] | None = None) -> tuple[str, ...]:
    """The free loss parameters (`LOSS_MECHANISMS`) to remove, or ``names`` among them."""
    free = result.problem.free
    chosen = [n for n in LOSS_MECHANISMS if n in free and (names is None or n in names)]
    return tuple(chosen)


def compare_mechanisms(result, names: Sequence[str] | None = None, *, datasets: Sequence | None = None,
                       executor: Executor | None = None, alpha: float = cmp.ALPHA,
                       progress: Progress | None = None) -> dict[str, cmp.Comparison]:
    """For each free loss mechanism, the fit without it against the full fit: LR with the
    boundary p-value, delta AIC/BIC, supported = p < alpha. Each variant is one task."""
    chosen = mechanisms_of(result, names)
    if not chosen:
        return {}
    spec = FitSpec.of(result, datasets)
    ex = executor or SerialExecutor()
    say = progress or (lambda s: None)
    say(f"comparing models without {', '.join(chosen)} on {ex.name} ({ex.workers} worker(s))")
    fits = ex.map(fit_variant, [VariantTask(spec, n) for n in chosen])
    out = comparisons(fits, alpha)
    for c in out.values():
        say(comparison_line(c))
    return out


def comparisons(fits: Sequence[VariantFit], alpha: float = cmp.ALPHA) -> dict[str, cmp.Comparison]:
    return {f.name: cmp.compare(f.name, f.m2ll_full, f.m2ll_reduced, f.n_samples, alpha) for f in fits}


def comparison_line(c: cmp.Comparison) -> str:
    return (f"without {c.name}: LR {c.lr_statistic:.4g}, p = {c.p_value:.3g}, delta AIC {c.delta_aic:.4g}, "
            f"delta BIC {c.delta_bic:.4g}: {'supported' if c.supported else 'NOT supported'}")


def profile_and_compare(result, names: Sequence[str] | None, compare_too: bool, *,
                        datasets: Sequence | None = None, executor: Executor | None = None,
                        settings: prof.ProfileSettings = prof.ProfileSettings(),
                        progress: Progress | None = None):
    """Profiles of ``names`` (none for an empty tuple) and, with ``compare_too``, the
    comparison, as one batch of executor tasks (better balanced than two). Returns
    (profiles, comparisons)."""
    names = check_names(result, names) if names != () else ()
    spec = FitSpec.of(result, datasets)
    chains = chain_tasks(spec, names, settings)
    variants = [VariantTask(spec, n) for n in (mechanisms_of(result) if compare_too else ())]
    ex = executor or SerialExecutor()
    say = progress or (lambda s: None)
    say(f"{len(chains)} profile chains and {len(variants)} model variants on {ex.name} ({ex.workers} worker(s))")
    done = ex.map(run_task, [*chains, *variants])
    profiles = assemble_profiles(spec, chains, done[:len(chains)], settings)
    comps = comparisons(done[len(chains):])
    for p in profiles.values():
        say(profile_line(result, p))
    for c in comps.values():
        say(comparison_line(c))
    return profiles, comps


def run_task(task):
    """An executor task of either kind."""
    return walk_chain(task) if isinstance(task, ChainTask) else fit_variant(task)
