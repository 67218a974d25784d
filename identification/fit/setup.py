"""The fit's problem, built and compiled: stages 1 and 2 of `stages.fit`.

* `build_setup`: the experiments, the free parameters, the problem
  (`objective.FitProblem`), the residual model (offsets, robust loss) and the noise
  levels to start from, as a `FitSetup`;
* `compile_residuals`: the residual function with its exact Jacobian, compiled once
  (or loaded from `program_store`) on the problem's padded twin (`buckets`);
* `run_optimiser`: one run of the chosen optimiser on them.

They are a module of their own because both the fit's stages (`stages`) and the
executor tasks that rebuild a fit in a worker process (`tasks`) need them.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import time
from typing import Callable, Sequence

import jax.numpy as jnp
import numpy as np

from ieha_jax import PARAM_NAMES, VARIANT_PARAM_NAMES, VARIANT_PARAMS, Params

from ..data.csv_files import gap_notes
from ..data.experiments import Experiment, check_positions_move, make_experiment
from . import buckets, program_store
from .initial_state import initial_coords, phase_coords
from .first_order import adam, lbfgs
from .objective import FitProblem, default_free, initial_sigma, program_fingerprint
from .optimize import (OptimResult, Tolerances, bind_data, levenberg_marquardt,
                       make_residual_functions)
from .residual_model import ResidualModel

METHODS = ("lm", "adam", "lbfgs")
FIRST_ROUND_DECREMENT = 5e-3
"""`Tolerances.decrement` of the fit before the first noise estimate: within
sqrt(2 * 5e-3) = 0.1 standard error of that fit's optimum, the residuals give the noise
levels to ~1e-4 relative; the re-fit with the new weights then meets the full
tolerance. Measured on data/ (docs/benchmarks.md, "Fit")."""

Say = Callable[[str], None]


@dataclasses.dataclass(frozen=True)
class FitSetup:
    """What the stages share: the problem, where its noise levels come from, the options."""

    problem: FitProblem
    notes: tuple[str, ...]
    sigma_given: tuple[str, ...]
    """Channels whose noise level the caller gave; the others are estimated."""
    sigma_start: dict[str, float]
    """Noise levels (SI) of the first fit: the given ones, else `initial_sigma`."""
    method: str
    tol: Tolerances
    tol_first: Tolerances
    """The first fit's tolerances: looser (`FIRST_ROUND_DECREMENT`) while noise levels are
    still to be estimated, since its weights are replaced afterwards and the re-fit
    converges to the full tolerance; ``tol`` itself otherwise."""
    dt: float
    model: ResidualModel = ResidualModel()
    """Offsets and robust loss between the compiled residuals and the optimiser."""

    @property
    def estimated(self) -> tuple[str, ...]:
        return tuple(c for c in self.problem.channels if c not in self.sigma_given)

    @functools.cached_property
    def row_groups(self) -> np.ndarray:
        """The channel of every residual row, as its index in `FitProblem.channels` (the
        groups whose noise level weights them: `curvature.rescaled`)."""
        blocks = self.problem.blocks()
        groups = np.zeros(sum(sl.stop - sl.start for _, _, sl in blocks), dtype=int)
        for _, c, sl in blocks:
            groups[sl] = self.problem.channels.index(c)
        return groups

    def sigma_vector(self, sigma: dict[str, float]) -> jnp.ndarray:
        """Noise levels as the residual functions take them (over `FitProblem.channels`)."""
        return jnp.asarray([sigma[c] for c in self.problem.channels])


@dataclasses.dataclass(frozen=True)
class CompiledResiduals:
    """The residual functions of (u, sigma vector), bound to the measurements."""

    residuals: Callable
    residuals_and_jacobian: Callable | None
    """Compiled for Levenberg-Marquardt only (None for the first-order methods)."""
    jitted_residuals_and_jacobian: Callable
    """Compiled on first use: the first-order methods' Jacobian at their optimum."""
    plain_residuals: Callable
    """Not compiled: the first-order methods differentiate it in reverse mode."""
    compile_s: float
    scan_residuals: Callable | None = None
    """The residuals alone, for the shaft-angle scan (`phase_scan`; None: ``residuals``),
    compiled in a thread beside the fit's own program (`_compile_scan_ahead`)."""


# --- 1. the problem -----------------------------------------------------------------

def build_setup(datasets: Sequence, *, free, fixed, sigma, method: str, dt: float, base: Params | None,
                tol: Tolerances, offsets: Sequence[str] = (), loss: str = "l2",
                loss_scale: float | None = None, initial_state: str = "rest",
                sensor_lags: Sequence = (), phase: str = "fit") -> FitSetup:
    """The experiments, the free set, the `FitProblem` and the starting noise levels;
    a `ValueError` that names what is wrong with the arguments. ``sensor_lags``:
    `sensor_lag.SensorLag` of the lagged channels (fitted or held). ``phase``: "fit"
    (default) makes the shaft angle at the first sample of every trace without an
    encoder column a nuisance coordinate (`initial_state.phase_coords`; MODEL.md section
    5: unknown unless an encoder is logged); "zero" keeps theta(0) = 0. With
    ``initial_state`` "fit" the phase is part of the fitted state either way. The notes
    name the files' channels with missing samples and the counts present (`gap_notes`)."""
    base = (Params() if base is None else base).replace(**(fixed or {}))
    experiments = [d if isinstance(d, Experiment) else make_experiment(d, dt=dt) for d in datasets]
    if not experiments:
        raise ValueError("no datasets to fit")
    for e in experiments:
        check_positions_move(e, base)
    free, notes = _free_set(experiments, free, fixed or {}, base.mechanisms)
    problem = FitProblem.build(experiments, free, base)
    if initial_state not in ("rest", "fit"):
        raise ValueError(f"unknown initial state {initial_state!r}; choose rest or fit")
    if initial_state == "fit":
        traces = [i for i, e in enumerate(experiments) if e.simulation is not None]
        if not traces:
            raise ValueError("--initial-state fit needs a transient or closed-loop trace; the files are "
                             "steady flow curves only")
        problem = problem.with_initial(initial_coords(i, experiments[i].dataset, base) for i in traces)
    elif phase not in ("fit", "zero"):
        raise ValueError(f"unknown phase {phase!r}; choose fit or zero")
    elif phase == "fit" and phase_traces(experiments):
        if method == "lm":
            problem = problem.with_initial(phase_blocks(experiments))
        else:  # the nuisance coordinates need the exact Jacobian (`nuisance`)
            notes.append(f"the shaft phases at the traces' first samples are not fitted with --method {method} "
                         "(theta(0) = 0, MODEL.md section 1); --method lm fits them")
    if sensor_lags:
        problem = problem.with_lags(sensor_lags)
    if not problem.free and not (problem.initial or any(g.fitted for g in problem.lags) or offsets):
        # With nothing of the model free, the nuisance alone may be fitted (`identification.validation`:
        # a held-out file's shaft angle and offsets at a fit's parameters).
        raise ValueError("no free parameters to fit")
    sigma_given = tuple(c for c in (sigma or {}) if c in problem.channels)
    unknown_ch = [c for c in (sigma or {}) if c not in problem.channels]
    if unknown_ch:
        raise ValueError(f"--sigma for channel(s) {unknown_ch} that no file measures; channels: "
                         f"{', '.join(problem.channels)}")
    missing = [c for c in offsets if c not in problem.channels]
    if missing:
        raise ValueError(f"--offsets for channel(s) {missing} that no file measures; channels: "
                         f"{', '.join(problem.channels)}")
    model = ResidualModel.build(problem.blocks(), offsets, loss, loss_scale)
    if (model.active or problem.fitted_states or problem.lags) and method != "lm":
        raise ValueError("sensor offsets, robust losses, fitted initial states and sensor lags need --method lm "
                         "(they act on the residuals and the exact Jacobian)")
    sigma_start = {**initial_sigma(problem), **(sigma or {})}
    estimated = [c for c in problem.channels if c not in sigma_given]
    tol_first = tol
    if estimated and method == "lm" and tol.decrement < FIRST_ROUND_DECREMENT:
        tol_first = dataclasses.replace(tol, decrement=FIRST_ROUND_DECREMENT)
    notes = [*notes, *(n for e in experiments if hasattr(e.dataset, "empty_channels") for n in gap_notes(e.dataset))]
    return FitSetup(problem, tuple(notes), sigma_given, sigma_start, method, tol, tol_first, dt, model)


def phase_traces(experiments) -> list[int]:
    """The experiments whose shaft phase at the first sample is unknown: transient and
    closed-loop traces (simulated, their pistons' force S_p P_v cos(theta) on the
    barrel) without an encoder column."""
    return [i for i, e in enumerate(experiments)
            if e.simulation is not None and getattr(e.dataset, "theta", None) is None]


def phase_blocks(experiments) -> list:
    """The nuisance blocks of the `phase_traces`: each trace's shaft phase, and its speed
    offset where its speed column is noisy (`noisy_speed`), as `build_setup` fits them."""
    return [phase_coords(i, speed_offset=noisy_speed(experiments[i])) for i in phase_traces(experiments)]


def fits_phases(experiments, phase: str, method: str) -> bool:
    """Whether `build_setup` with ``initial_state`` "rest" gives these experiments phase
    blocks (``phase`` "fit", Levenberg-Marquardt, a trace without an encoder)."""
    return phase == "fit" and method == "lm" and bool(phase_traces(experiments))


SPEED_OFFSETS = True
"""Whether a trace without an encoder whose speed column is a noisy measurement fits the
offset of its mean speed beside its phase (`initial_state.phase_coords`). Measured on
issue 26's set (experiments/bench_realities_study.py, the speed column modelled by its
harmonics), the lagged fit's worst |z| with the offsets and without: seed 3 2.45 and 6.26
(b_v), seed 6 (other true values) 2.24 and 6.25 (F_C), seed 1 3.93 and 4.24; the price is the plain fit of lagged files, which the
offsets help to wander before the warnings name --sensor-lag (seed 1: 295 s against 80 s)."""


def noisy_speed(experiment) -> bool:
    """Whether the trace's speed column is a measurement with noise (not a set point:
    `measured_inputs.handled_speed`), so that its mean is uncertain."""
    h = getattr(experiment, "speed_handling", None)
    return SPEED_OFFSETS and h is not None and h.action != "as is"


def _free_set(experiments, free, fixed: dict, mechanisms=()) -> tuple[Sequence[str], list[str]]:
    """The free parameters (given, or MODEL.md's unknowns and the active variants'
    parameters that the data inform, less the fixed ones) and the notes on those left out."""
    notes: list[str] = []
    if free is None:
        free, notes = default_free(experiments, mechanisms)
        free = tuple(n for n in free if n not in fixed)
    bad = [n for n in free if n not in PARAM_NAMES]
    if bad:
        raise ValueError(f"unknown parameter(s) {bad}; the parameters are {', '.join(PARAM_NAMES)}")
    inactive = [n for n in free if n in VARIANT_PARAM_NAMES and not any(
        n in VARIANT_PARAMS[m] for m in mechanisms)]
    if inactive:
        raise ValueError(f"{', '.join(inactive)} belong to a mechanism variant that is not active; add it with "
                         f"--mechanisms ({', '.join(m for m, names in VARIANT_PARAMS.items() if set(names) & set(inactive))})")
    clash = sorted(set(free) & set(fixed))
    if clash:
        raise ValueError(f"parameter(s) {clash} are both free and fixed")
    return free, notes


# --- 2. the compiled residuals ------------------------------------------------------

def compile_residuals(setup: FitSetup, compile_cache: dict | None, say: Say,
                      on_lowered: Callable[[], None] | None = None) -> CompiledResiduals:
    """The residual functions of the problem, compiled once (or taken from the cache), on its
    padded twin (`buckets`: files of similar lengths share the program); the functions drop
    the padded rows after each call, so they compute the problem's own (r, J).
    ``on_lowered``: as `program_store.load_or_compile`'s (called at once for a cached program)."""
    problem = setup.problem
    padding = buckets.padding_of(problem)
    twin = padding.problem
    res_fn, res_jac_fn = make_residual_functions(twin.residuals)
    u0 = problem.start_coords()
    t_c = time.perf_counter()
    say(f"compiling the simulation and its exact Jacobian ({len(problem.experiments)} experiments, "
        f"{len(problem.free)} free parameters) ...")
    data = twin.measured_data()
    key = program_fingerprint(twin, setup.method, setup.dt)
    args = (jnp.asarray(u0), setup.sigma_vector(setup.sigma_start), data)
    scan: dict = {}
    if setup.method == "lm" and problem.initial and not problem.fitted_states:
        on_lowered = functools.partial(_compile_scan_ahead, res_fn, f"{key}:scan", args, compile_cache, scan,
                                       on_lowered)
    if compile_cache is not None and key in compile_cache:
        raw_res, raw_jac = compile_cache[key]
        if on_lowered is not None:
            on_lowered()
    else:
        # Levenberg-Marquardt evaluates residuals and Jacobian together at every trial
        # point (`levenberg_marquardt` with res_fn=None), so only that function is
        # compiled (no second simulation per accepted step); the others need the residuals.
        # Loaded from the program store (issue 15) when a session compiled these kinds and
        # lengths of files before: no tracing; else traced, lowered, compiled and kept.
        fn = res_jac_fn if setup.method == "lm" else res_fn
        program = program_store.load_or_compile(fn, f"{key}:{setup.method == 'lm'}", args, on_lowered)
        raw_res, raw_jac = (None, program) if setup.method == "lm" else (program, None)
        if compile_cache is not None:
            compile_cache[key] = (raw_res, raw_jac)
    real = functools.partial(buckets.real_rows_only, padding=padding)
    compiled_jac = real(bind_data(raw_jac, data)) if raw_jac is not None else None
    if raw_res is not None:
        compiled_res = buckets.real_residuals_only(bind_data(raw_res, data), padding)
    else:
        compiled_res = lambda u, s: compiled_jac(u, s)[0]  # noqa: E731
    scan_res = None
    if "program" in scan:  # waited for here, so that compile_s counts it (it ran beside the fit's)
        program = scan["program"]
        program = program.result() if isinstance(program, concurrent.futures.Future) else program
        if compile_cache is not None:
            compile_cache[f"{key}:scan"] = program
        scan_res = buckets.real_residuals_only(bind_data(program, data), padding)
    compile_s = time.perf_counter() - t_c
    say(f"compiled in {compile_s:.1f} s")
    # Unpadded for reverse mode (the first-order methods): no cotangent through the padding.
    return CompiledResiduals(compiled_res, compiled_jac, real(bind_data(res_jac_fn, data)),
                             bind_data(problem.residuals, problem.measured_data()), compile_s, scan_res)


SCAN_THREAD_NAME = "ieha-scan-compile"


def _compile_scan_ahead(res_fn, key: str, args, compile_cache: dict | None, scan: dict,
                        then: Callable[[], None] | None) -> None:
    """Put into ``scan["program"]`` (and ``compile_cache[key]``) the residuals alone,
    compiled (or loaded from the program store) in a thread of its own: the shaft-angle
    scan's 8 evaluations are simulations without the Jacobian's tangents. Called once the
    fit's own program is lowered (XLA then leaves the GIL); ``then`` (the score tests'
    compile, `variant_scores.compile_columns_ahead`) is called once the scan's program is
    lowered in turn, so that no two tracings compete for the GIL."""
    held = None if compile_cache is None else compile_cache.get(key)
    if held is not None:
        scan["program"] = held
        if then is not None:
            then()
        return
    scan["program"] = program_store.load_or_compile_in_thread(res_fn, key, args, SCAN_THREAD_NAME, then)
    if compile_cache is not None:
        compile_cache[key] = scan["program"]


def run_optimiser(setup: FitSetup, compiled: CompiledResiduals, on_iteration, u_start, sigma: dict[str, float],
              start_index: int, *, tol: Tolerances, initial: tuple | None = None,
              model: ResidualModel | None = None, deadline: float | None = None,
              reweigh_rtol: float | None = None, carried: np.ndarray | None = None) -> OptimResult:
    """One run of the chosen optimiser from u_start with the residuals weighted by sigma
    (and transformed by ``model``, by default the setup's: offsets, robust loss);
    ``deadline``: a `time.perf_counter` time at which Levenberg-Marquardt stops;
    ``reweigh_rtol``, ``carried``: as `optimize.levenberg_marquardt`'s."""
    cb = (lambda info: on_iteration(start_index, info)) if on_iteration else None
    s = setup.sigma_vector(sigma)
    model = setup.model if model is None else model
    if setup.method == "lm":
        res_jac = model.wrap(compiled.residuals_and_jacobian) if model.active else compiled.residuals_and_jacobian
        return levenberg_marquardt(None, res_jac, u_start, s, tol=tol, callback=cb, initial=initial,
                                   deadline=deadline, reweigh_rtol=reweigh_rtol, row_groups=setup.row_groups,
                                   carried=carried)
    if setup.method == "adam":
        return adam(compiled.plain_residuals, u_start, s, tol=tol, callback=cb)
    return lbfgs(compiled.plain_residuals, u_start, s, tol=tol, callback=cb)
