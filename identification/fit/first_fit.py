"""Stage 3 of `stages.fit`: the first fit from every start, each choice between
candidates made by likelihood (issue 35).

For each start point, in order:

1. *enter*: with fitted initial states, multiple shooting (`shooting_starts`, Bock 1981:
   a wide basin); else, where shaft angles are fitted, the angle scan
   (`phase_scan.scanned_start`);
2. *fit*: single shooting (Levenberg-Marquardt) from there;
3. *fallback*: where single shooting entered and the fit ends off the data
   (`wrong_basin`), multiple shooting from the same start under a time budget
   (`fallback_budget_s`), unless the misfit is the model's (`model_misfit`): when the
   mechanism variants that the score tests call significant explain at least half of the
   excess misfit (`variant_scores.MISFIT_SHARE`), no start mends it, and the fallback is
   skipped with a note naming them. A misfit that no variant covers still reads as a wrong
   basin, and the budget is what bounds a fallback that cannot help it. (Tried and
   removed: a channel misfit alike in 8 windows of its trace, within a factor 3, called a
   misfit; it called phase set P16's wrong basin one: y_mm and e_mm 70 noise levels off
   alike over the trace from MODEL.md's defaults.) Where multiple shooting entered, its
   fit is the first fit and has no fallback. (Removed: a second multiple shooting with
   segments half as long where that fit ended off the data. Stress set S6 once needed it
   (37.6 standard errors off without it, docs/multiple-shooting.md); on this code it ran
   for none of the 14 stress sets and none of 11 random starts of data/realistic's basin
   test, those that needed it once among them: docs/architecture.md.)

Every choice between two candidates, and between starts, is the higher
`likelihood.fit_log_likelihood` (the noise levels profiled out), never the lower
weighted cost.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Callable

import jax.numpy as jnp
import numpy as np

from ieha_jax import PARAM_NAMES

from . import phase_scan, shooting, tasks, variant_scores
from .likelihood import fit_log_likelihood
from .initial_state import THETA_SCAN
from .objective import FitProblem, search_bounds
from .optimize import IterationInfo, OptimResult
from .result import FitError, StartReport
from .robust import mad_sigma
from .setup import CompiledResiduals, FitSetup, Say

FALLBACK_MIN_S = 60.0
FALLBACK_FACTOR = 3.0
"""The fallback's default time budget: the larger of `FALLBACK_MIN_S` and this times the
first fit's own time (issue 35, item 3)."""


@dataclasses.dataclass(frozen=True)
class FirstFit:
    """The optimiser's results from every start, and which is best."""

    results: tuple[OptimResult, ...]
    reports: tuple[StartReport, ...]
    best_index: int
    compile_s: float = 0.0
    """Seconds spent compiling the multiple-shooting segments' program (a compile, not the fit's work)."""
    notes: tuple[str, ...] = ()
    """What the user should know of this stage: a fallback cut short at its budget."""

    @property
    def best(self) -> OptimResult:
        return self.results[self.best_index]


def start_points(problem: FitProblem, starts: int, seed: int, start: dict[str, float] | None = None) -> list[np.ndarray]:
    """The base values (with ``start``'s values where given), then ``starts - 1`` points
    drawn inside `search_bounds` (log-uniformly for a positive range)."""
    rng = np.random.default_rng(seed)
    unknown = sorted(set(start or {}) - set(PARAM_NAMES))
    if unknown:
        raise ValueError(f"the start names unknown parameter(s) {unknown}")
    points = [problem.start_coords({n: v for n, v in (start or {}).items() if n in problem.free})]
    for _ in range(starts - 1):
        vals = {}
        for n in problem.free:
            lo, hi = search_bounds(n)
            vals[n] = float(np.exp(rng.uniform(np.log(lo), np.log(hi)))) if lo > 0 else float(rng.uniform(lo, hi))
        points.append(problem.start_coords(vals))
    return points


BASIN_SCALE = 3.0
"""A first fit whose residuals on a transient channel of a trace have a robust scale
(1.4826 x the median absolute residual, in units of the channel's model-free noise
level, `objective.initial_sigma`) above this is off the data (`wrong_basin`). At the
optimum the scale is ~1 (data/: 0.98-1.05); in a wrong basin it is tens to hundreds (a
designed test fitted from the defaults: 40 on p_bar). The median keeps spikes out."""
ON_DATA_SCALE = 1.2
"""A first fit that did not converge, or whose loss parameter ran off (`shooting.ran_off`),
is still on the data where every transient channel's robust scale (as `BASIN_SCALE`'s) is
within this: its stall is a flat direction or a bound (a parameter whose truth is 0), which
the fallback cannot change (`wrong_basin`); a parameter run off is fitted again from its
plausible range instead (`_from_the_range`), a single-shooting fit. Measured (2026-12-24):
phase set P1 with F_C 0 in its truth stalls with F_C at 4e-8 N and scales 1.00-1.07; the
fallback took 94 s more and ended at the same likelihood. The first fits that the fallback
mends are at 1.3-143 (P5), a converged right one (P11) at 0.90-1.15."""


def _scales(setup: FitSetup, r: np.ndarray) -> list[tuple[float, str, str, slice]]:
    """(scale, file, channel, rows) of every transient channel, the largest scale first."""
    out = []
    for i, c, sl in setup.problem.blocks():
        if setup.problem.experiments[i].simulation is None or c == "flow_lpm" or sl.stop <= sl.start:
            continue
        out.append((mad_sigma(r[sl]), Path(setup.problem.experiments[i].name).name, c, sl))
    return sorted(out, key=lambda w: -w[0])


def _off_data(setup: FitSetup, r: np.ndarray) -> list[tuple[float, str, str, slice]]:
    """(scale, file, channel, rows) of every transient channel fitted above `BASIN_SCALE`."""
    return [w for w in _scales(setup, r) if w[0] > BASIN_SCALE]


def wrong_basin(setup: FitSetup, compiled: CompiledResiduals, result: OptimResult) -> str | None:
    """Why a single-shooting first fit is not at the optimum's basin (None: no sign of it):
    not converged, a loss parameter run off along a flat direction (`shooting.ran_off`),
    or a transient trace's channel fitted far worse than its noise (`BASIN_SCALE`). The
    first two are no sign where every transient channel is on the data (`ON_DATA_SCALE`)."""
    off = shooting.ran_off(setup.problem, result.u)
    if not result.converged or off:
        scales = _scales(setup, _rows(setup, compiled, result))
        if scales and scales[0][0] <= ON_DATA_SCALE:
            return None
        if not result.converged:
            return f"it did not converge ({result.status})"
        return ", ".join(f"{n} ran off to {v:.3g}" for n, v in off.items())
    worst = _off_data(setup, _rows(setup, compiled, result))
    if not worst:
        return None
    return f"{worst[0][1]}'s {worst[0][2]} is fitted at {worst[0][0]:.3g} times its noise level"


def _rows(setup: FitSetup, compiled: CompiledResiduals, result: OptimResult) -> np.ndarray:
    if result.r is not None:
        return np.asarray(result.r)
    return np.asarray(compiled.residuals(jnp.asarray(result.u), setup.sigma_vector(setup.sigma_start)))


def model_misfit(setup: FitSetup, result: OptimResult, compile_cache: dict | None = None,
                 timings: dict | None = None, say: Callable[[], None] | None = None) -> variant_scores.Misfit | None:
    """What the mechanism variants explain of a first fit's misfit (`variant_scores.misfit_share`,
    at the fit's starting noise levels); None where no variant can be tested: a fit with
    sensor offsets or a robust loss (their residuals are not plain least squares), or
    without its Jacobian. ``say``: called once before the tests' program is compiled or run."""
    if (not variant_scores.variants_to_test(setup.problem) or setup.model.active or result.J is None
            or result.r is None):
        return None
    if say is not None:
        say()
    variants, labels, _, columns = variant_scores.variant_columns(
        setup.problem, result.u, setup.sigma_start, dt=setup.dt, compile_cache=compile_cache, timings=timings)
    return variant_scores.misfit_share(np.asarray(result.J), np.asarray(result.r), columns, labels,
                                       variant_scores.ALPHA / len(variants))


def log_likelihood_of(setup: FitSetup, compiled: CompiledResiduals, result: OptimResult) -> float:
    """The first fit's candidate's log-likelihood at the starting noise levels (its
    weights; the estimated channels' noise profiled out, `likelihood`)."""
    if not math.isfinite(result.cost) or result.status == "nan":
        return -math.inf
    if result.r is None:  # a first-order method's run
        r = np.asarray(compiled.residuals(jnp.asarray(result.u), setup.sigma_vector(setup.sigma_start)))
        result = dataclasses.replace(result, r=setup.model.first_fit_model().apply(r)[0])
    ll = fit_log_likelihood(setup.problem, setup.model.first_fit_model(), result.r, setup.sigma_start,
                            setup.estimated)
    return ll if math.isfinite(ll) else -math.inf


def fallback_budget_s(first_fit_s: float, budget_s: float | None) -> float:
    """The fallback's time budget [s]: ``budget_s`` where given, else the larger of
    `FALLBACK_MIN_S` and `FALLBACK_FACTOR` times the first fit's time."""
    return float(budget_s) if budget_s is not None else max(FALLBACK_MIN_S, FALLBACK_FACTOR * first_fit_s)


def first_fit(setup: FitSetup, optimise: Callable, *, starts: int, seed: int, say: Say, executor=None,
              on_iteration: Callable[[int, IterationInfo], None] | None = None, start: dict | None = None,
              shooting_segment_s: float = shooting.DEFAULT_SEGMENT_S, compiled: CompiledResiduals,
              fallback_segment_s: float = 0.0, fallback_s: float | None = None,
              compile_cache: dict | None = None) -> FirstFit:
    """From every start, the steps of the module docstring; `FitError` when every start
    ends in NaN/inf. ``fallback_segment_s``: the plain fit's fallback segments (0: none);
    ``fallback_s``: the fallback's time budget [s] (None: `fallback_budget_s`'s default);
    ``compile_cache``: the caller's (`stages.fit`), for the score tests' program.

    With an ``executor`` and starts > 1, the single-shooting runs are its tasks
    (`tasks.run_start`) and ``on_iteration`` gets each start's history afterwards."""
    problem = setup.problem
    points = start_points(problem, starts, seed, start)
    built: dict[float, shooting.ShootingProblem] = {}
    entered, compile_s = shooting_starts(setup, points, shooting_segment_s, say, compiled, built)
    t0 = time.perf_counter()
    if executor is not None and starts > 1:
        say(f"{starts} starts on {executor.name} ({executor.workers} worker(s))")
        results = list(executor.map(tasks.run_start, tasks.start_tasks(setup, entered)))
        for k, r in enumerate(results):
            say(f"start {k + 1}/{starts} (on {executor.name}): cost {r.cost:.6g}, {r.status}")
            for info in r.history if on_iteration else ():
                on_iteration(k, info)
    else:
        results = []
        for k, us in enumerate(entered):
            if starts > 1:
                say(f"start {k + 1}/{starts}")
            results.append(optimise(us, setup.sigma_start, k, tol=setup.tol_first))
    first_s = (time.perf_counter() - t0) / max(len(results), 1)
    notes: list[str] = []
    segment_s = _fallback_segment(setup, built, fallback_segment_s)
    if segment_s > 0:
        budget = fallback_budget_s(first_s, fallback_s)
        fallen = [_shooting_fallback(setup, compiled, optimise, k, points[k], r, segment_s, say, built, budget, notes,
                                     compile_cache) for k, r in enumerate(results)]
        results = [r for r, _ in fallen]
        compile_s += sum(c for _, c in fallen)
    lls = [log_likelihood_of(setup, compiled, r) for r in results]
    reports = [StartReport(k, _values(problem, us), r.cost, r.converged, r.iterations, r.status,
                           _values(problem, r.u)) for k, (us, r) in enumerate(zip(points, results))]
    finite = [i for i, r in enumerate(results) if math.isfinite(r.cost) and r.status != "nan"]
    if not finite:
        raise FitError("every start ended in NaN/inf: " + "; ".join(r.message for r in results))
    best = max(finite, key=lambda i: (lls[i], -results[i].cost))
    return FirstFit(tuple(results), tuple(reports), best, compile_s, tuple(dict.fromkeys(notes)))


def _fallback_segment(setup: FitSetup, entered_by: dict, fallback_segment_s: float) -> float:
    """The fallback's segment length [s]: ``fallback_segment_s`` where single shooting
    entered; 0 (none) where multiple shooting did (``entered_by``: its programs), with
    fitted sensor lags or a residual model (multiple shooting holds those coordinates out
    of its vector) or a first-order method."""
    if not entered_by and setup.method == "lm" and not setup.problem.lags and not setup.model.active:
        return fallback_segment_s
    return 0.0


def _merged(kept: OptimResult, *runs: OptimResult) -> OptimResult:
    """``kept`` with the simulations and Jacobians of every run counted."""
    others = [r for r in runs if r is not kept]
    return dataclasses.replace(kept, n_evaluations=kept.n_evaluations + sum(r.n_evaluations for r in others),
                               n_jacobians=kept.n_jacobians + sum(r.n_jacobians for r in others))


def _shooting_fallback(setup: FitSetup, compiled: CompiledResiduals, optimise: Callable, k: int,
                       point: np.ndarray, result: OptimResult, segment_s: float, say: Say, built: dict,
                       budget_s: float, notes: list[str], compile_cache: dict | None = None) -> tuple[OptimResult, float]:
    """Step 3 of the module docstring: multiple shooting then single shooting from
    ``point`` when ``result`` is in a wrong basin and not a model misfit (`model_misfit`),
    within ``budget_s`` seconds; the candidate of the higher likelihood, and the seconds
    spent compiling (the segments, ``built``: their programs by length, built once for all
    starts; the score tests' directions)."""
    if not any(e.simulation is not None for e in setup.problem.experiments) or not math.isfinite(result.cost):
        return result, 0.0
    why = wrong_basin(setup, compiled, result)
    if why is None:
        off = shooting.ran_off(setup.problem, result.u)
        if not result.converged or off:
            say(f"single shooting ended {result.status} with every trace channel within {ON_DATA_SCALE:g} noise "
                "levels: on the data (a flat direction or a bound), no multiple-shooting fallback")
        return (_from_the_range(setup, compiled, optimise, k, result, say) if off else result), 0.0
    timings: dict = {}
    misfit = model_misfit(setup, result, compile_cache, timings,
                          say=lambda: say(f"single shooting ended off the data ({why}): the score tests of the "
                                          "mechanism variants first, to tell a model misfit from a wrong basin ..."))
    if misfit is not None and misfit.is_misfit:
        names = ", ".join(misfit.variants)
        say(f"the score tests of the mechanism variants explain {100 * misfit.share:.0f} % of the first fit's "
            f"excess misfit ({names}): a model misfit, not a wrong basin; multiple shooting skipped")
        notes.append(f"the model misfits the data: the mechanism variants {names} explain "
                     f"{100 * misfit.share:.0f} % of the first fit's excess misfit (score tests), so the "
                     f"multiple-shooting fallback, which mends a wrong basin and not a model, was skipped; try "
                     f"--mechanisms {','.join(misfit.variants)}")
        return result, timings.get("compile_s", 0.0)
    say(f"single shooting ended in a wrong basin ({why}, cost {result.cost:.6g}): multiple shooting from the "
        f"same start, {1e3 * segment_s:g} ms segments, within {budget_s:.0f} s")
    t0 = time.perf_counter()
    entered, compile_s = shooting_starts(setup, [point], segment_s, say, compiled, built,
                                         deadline=t0 + budget_s)
    if np.array_equal(entered[0], np.asarray(point, dtype=float)):
        # The budget ran out before the first round: single shooting from the same start
        # again would repeat the first fit (measured: a 1 s budget on a 5 s trace at 10 kHz
        # overran by 135 s, 8 multiple-shooting Jacobians in the angle scan and 72 s in one
        # round's first iteration, before this check and the scan's own).
        notes.append(f"the multiple-shooting fallback was cut short at its time budget of {budget_s:.0f} s "
                     "(--fallback-budget-s) before its first round; the first fit is kept")
        say("multiple shooting used up its time budget: the first fit is kept")
        return result, compile_s
    again = optimise(entered[0], setup.sigma_start, k, tol=setup.tol_first,
                     deadline=t0 + budget_s + compile_s)
    if time.perf_counter() - t0 - compile_s > budget_s:
        notes.append(f"the multiple-shooting fallback was cut short at its time budget of {budget_s:.0f} s "
                     "(--fallback-budget-s)")
    better, ll0, ll1 = _likelier(setup, compiled, result, again)
    say(f"after multiple shooting: cost {again.cost:.6g}, {again.status}, log-likelihood {ll1:.6g} against the "
        f"first fit's {ll0:.6g}; kept the "
        + (f"fit from the {1e3 * segment_s:g} ms segments" if better is again else "first fit"))
    return _merged(better, result, again), compile_s


def _likelier(setup: FitSetup, compiled: CompiledResiduals, first: OptimResult,
              again: OptimResult) -> tuple[OptimResult, float, float]:
    """(the candidate of the higher likelihood, ``again`` only where strictly higher; the
    first's log-likelihood; again's), by `log_likelihood_of`."""
    ll0, ll1 = log_likelihood_of(setup, compiled, first), log_likelihood_of(setup, compiled, again)
    return (again if ll1 > ll0 else first), ll0, ll1


def _from_the_range(setup: FitSetup, compiled: CompiledResiduals, optimise: Callable, k: int,
                    result: OptimResult, say: Say) -> OptimResult:
    """A first fit on the data with a loss parameter run off (`shooting.ran_off`: its truth
    may be 0, or a flat direction took it there) fitted again from that parameter's plausible
    range (`shooting.into_search_bounds`); the candidate of the higher likelihood. Phase
    set P1 with F_C = 0 in its truth: F_C runs off to 4e-8 N again, the same likelihood."""
    reset = shooting.into_search_bounds(setup.problem, result.u, say, stage="single shooting")
    again = optimise(reset, setup.sigma_start, k, tol=setup.tol_first)
    better, ll0, ll1 = _likelier(setup, compiled, result, again)
    say(f"from the plausible range: {again.status}, log-likelihood {ll1:.6g} against {ll0:.6g}; kept the "
        + ("new fit" if better is again else "first fit"))
    return _merged(better, result, again)


def shooting_starts(setup: FitSetup, points: list[np.ndarray], segment_s: float, say: Say,
                    compiled: CompiledResiduals, built: dict | None = None,
                    deadline: float | None = None) -> tuple[list[np.ndarray], float]:
    """Each start point moved to the multiple-shooting solution (`shooting.shooting_fit`,
    least squares with the offsets): the start of single shooting; and the seconds spent
    compiling the segments' program (none where ``built``, {segment_s: ShootingProblem},
    holds it already; a new one is added to it). Where no transient trace is fitted, with
    ``segment_s`` 0, or with a first-order method: the points with each trace's shaft
    angle from the scan (`phase_scan.scanned_start`)."""
    problem = setup.problem
    if not any(e.simulation is not None for e in problem.experiments) or segment_s <= 0 or setup.method != "lm":
        if not problem.initial:
            return points, 0.0
        out = []
        for k, p in enumerate(points):
            u, angles = phase_scan.scanned_start(setup, compiled, p)
            out.append(u)
            say(f"initial shaft angles{f' of start {k + 1}' if len(points) > 1 else ''} (best of {THETA_SCAN} "
                "around the turn): " + ", ".join(
                    f"{Path(problem.experiments[b.experiment].name).name} {a:.2f} rad"
                    for b, a in zip(problem.initial, angles)))
        return out, 0.0
    t0 = time.perf_counter()
    built = {} if built is None else built
    compile_s = 0.0
    if segment_s not in built:
        say(f"multiple shooting: compiling the segments' program ({1e3 * segment_s:g} ms segments) ...")
        built[segment_s] = shooting.build(problem, segment_s)
        compile_s = built[segment_s].compile_s
    sp = built[segment_s]
    say("multiple shooting: " + ", ".join(
        f"{Path(problem.experiments[s.experiment].name).name} {s.n_segments} segments of {s.length} samples"
        for s in sp.traces) + (f"; compiled in {compile_s:.1f} s" if compile_s else ""))
    out = []
    for k, point in enumerate(points):
        if len(points) > 1:
            say(f"multiple shooting from start {k + 1}/{len(points)}")
        end = None if deadline is None else deadline + compile_s
        point = shooting.best_phases(sp, point, setup.sigma_start, deadline=end)
        if end is not None and time.perf_counter() > end:
            say("multiple shooting: its time budget ran out in the scan of the shaft angles, before its "
                "first round")
            out.append(point)
            continue
        u, _, worst = shooting.shooting_fit(sp, point, setup.sigma_start, model=setup.model.first_fit_model(),
                                            say=say, deadline=end)
        out.append(u if np.all(np.isfinite(u)) else point)
    say(f"multiple shooting done in {time.perf_counter() - t0 - compile_s:.1f} s (and {compile_s:.1f} s "
        "of compile)")
    return out, compile_s


def _values(problem: FitProblem, u) -> dict[str, float]:
    return {n: float(problem.transforms[n].to_value(u[i])) for i, n in enumerate(problem.free)}
