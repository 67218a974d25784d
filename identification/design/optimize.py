"""Optimising the bench signals on the design criterion (issue 16, item 2).

The criterion (`information.design_criterion`) is differentiated with respect to the
signals' Fourier coefficients (`signals.DesignSignals`) by nesting JAX transforms:
`jax.value_and_grad` (reverse mode, over the coefficients) of a function that takes
`jax.jacfwd` (forward mode, over the 6 parameter coordinates) of the simulation. The
reverse pass stores the tangent simulation; ``checkpoint=True`` rematerialises each
10 kHz sample interval instead (`ieha_jax.simulate`'s ``checkpoint``), for long tests.

The compiled program is large (reverse over forward over the implicit stages): XLA's
CPU backend takes minutes to optimise it at its default level and ~1 minute at level 0
(`COMPILER_OPTIONS`; measured on the 2-core machine), for run times that differ little.
Everything that varies between calls (coefficients, prior coordinates, noise levels,
--with information) is an argument, so one compiled program serves every start, every
iteration and, through JAX's persistent cache, every later run of the same shape.

Descent (`design_signals`): optax's Adam moments (``scale_by_adam``) with a step that is
halved, and the point and moments reset to the best one seen, whenever the criterion rises
above the best by more than ``backtrack`` (the criteria are not smooth where eigenvalues
cross, and a constant step oscillated there: 260 ms, step 0.1, -11.2 then -8.6). The
best point seen is kept, so a start never ends worse than it began. The starts are warm
(zero coefficients on a reference's squashed-domain offset, `signals.DesignSignals.offset_of`:
0.99 times the reference, perturbed by the band-limited series inside tanh; the best
reference first), then random or screened (``DescentSettings.screen``: the best of many
random draws scored by forward mode, optionally on their mean over draws from the prior's
covariance, `study.screen_random_starts`, `study.rerank_robustly`); with the best reference
as a start, the design is as good as every reference by construction, up to that 1 % of
amplitude. At 260 ms the screened squashed tones start far below the references (-11.8
against -10.3 at 2.5e-6 s), and the descent took them to -12.9 in 40 steps.

Multi-start runs through an executor (``map(fn, tasks)``: `identification.engine`'s
`SerialExecutor`, `ProcessExecutor` or `DaskExecutor`): each task is one start, and each
process compiles the gradient once (`_compiled_gradient`'s cache, keyed by the problem's
fingerprint). Without an executor the starts run here, reporting every iteration.
Progress goes through callbacks, never to the screen.
"""

from __future__ import annotations

import dataclasses
import hashlib
import pickle
import time
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .eccentricity import make_eccentricity_function, scale_to_limit
from .information import INNER_DT, DesignProblem, design_criterion, make_information_function, predict
from .signals import DesignSignals

COMPILER_OPTIONS = {"xla_backend_optimization_level": 0}
"""XLA options of the criterion's gradient: compile ~1 min instead of ~4 (module docstring)."""


@dataclasses.dataclass(frozen=True)
class DescentSettings:
    """The descent: Adam's initial step (coefficient units; s(t) has unit scale and the
    criterion curves sharply on the scale of 1e-2 in them), the gradient evaluations per
    start, the number of starts (warm ones first) and the seed of the random ones, their
    scale; ``backtrack``: the rise of the criterion above the best that halves the step
    (module docstring; the criterion is rough on the scale of one step, measured on 40 ms
    tests: rises of 0.05-0.1 come and go, and a threshold of 0.05 halved the step down to
    nothing within 20 steps); the descent stops when the step falls below ``min_step_ratio``
    of the initial one."""

    learning_rate: float = 0.05
    iterations: int = 100
    starts: int = 1
    seed: int = 0
    start_scale: float = 1.5
    backtrack: float = 0.5
    min_step_ratio: float = 1e-3
    checkpoint: bool = False
    dt: float = INNER_DT
    warm_starts: int | None = None
    """How many of the starts are warm (the best references'); None: as many as there are
    references, up to ``starts``; 0: none, every start is random (or screened)."""
    screen: int = 0
    """Random candidates scored on the criterion by forward mode alone (~0.15 s each at
    260 ms against ~4 s for a gradient) before the descent; the random starts are the best
    of them. 0: the random starts are the first draws. Measured at 260 ms (prior fitted on
    data/, E criterion): 15 draws of scale 1.5 scored -6.8 .. -10.3, the best reference -10.0,
    so the draw matters more than most of a descent does."""
    screen_draws: int = 0
    """Parameter sets drawn from the prior's covariance at which the best ``screen_rescored``
    draws are scored again; they are then ranked on the mean criterion over the prior and
    these draws (a Bayesian criterion). 0: ranked at the prior alone. Measured at 260 ms:
    the best of 300 draws at the prior (-12.76) ranged over -10.6 .. -12.3 at 8 draws, and
    its fit on the truth had a largest rel. stderr 2.7x its prediction."""
    screen_rescored: int = 16
    screen_references: bool = False
    """Whether the best reference competes with the screened draws for the screened starts
    (ranked with them, on the same mean over the prior's draws): the design then starts
    from the better of the two. Measured at 260 ms with a limit on |E| of 0.48 mm: the best
    of 200 screened draws scored -6.6 against the chirp's -7.7."""
    descent_draws: int = 0
    """Parameter sets drawn from the prior's covariance that the descent averages over, with
    the prior: it minimises the mean criterion over them (a Bayesian criterion) rather than
    the prior's point value. Each is run at its own shaft angle at the first sample, spread
    evenly over the turn (a bench without an encoder index cannot choose it, and the
    pistons' forcing, and so E and the information, depend on it). Each step takes the gradient at one of them in turn (a
    gradient costs ~17 forward-mode evaluations, measured at 260 ms) and keeps or rejects
    the step on the mean over all of them by forward mode (`_descend`). 0: the prior alone."""
    project: bool = False
    """Whether every step is judged after the projection of its X onto the limit on |E|
    (`eccentricity.scale_to_limit` over the judged shaft angles at the prior; issue 39,
    item 2's first route): the history, the best point kept and the backtracking are then
    those of the projected tests, which the handed-back test is made of; False: the
    penalty alone steers the descent and the result is restored at the end
    (`study.judge_candidates`). Measured in docs/design.md."""


@dataclasses.dataclass(frozen=True)
class IterationRecord:
    start: int
    iteration: int
    criterion: float
    grad_norm: float
    elapsed_s: float


@dataclasses.dataclass(frozen=True)
class StartResult:
    index: int
    coefficients: np.ndarray
    criterion: float
    history: tuple[float, ...]
    """The criterion at every gradient evaluation (overshoots included)."""
    offset: np.ndarray
    """The start's squashed-domain offset (the signals are ``signals(coefficients, offset)``)."""
    origin: str = "random"
    """Where the start came from: a reference's label, or "random"."""


@dataclasses.dataclass(frozen=True)
class DesignResult:
    coefficients: np.ndarray
    x: np.ndarray
    fc: np.ndarray
    criterion: float
    best_start: int
    starts: tuple[StartResult, ...]
    compile_s: float
    optimise_s: float


@dataclasses.dataclass(frozen=True)
class StartTask:
    """One start for an executor (picklable: a process compiles the gradient from it once)."""

    problem: DesignProblem
    signals: DesignSignals
    settings: DescentSettings
    coefficients: np.ndarray
    offset: np.ndarray
    """(2, n_samples): the squashed-domain offset of X and F_c (`DesignSignals.offset_of`)."""
    index: int
    origin: str
    draws: np.ndarray | None = None
    """(K, n_free + 1): the coordinates of the parameter sets the descent averages over
    besides the prior's, each with the shaft angle at the first sample [rad] in the last
    column (``DescentSettings.descent_draws``); None: the prior alone, at angle 0."""


_COMPILED: dict = {}
"""This process's compiled gradients, by problem fingerprint (a cache, not state: its
values are pure functions of their keys)."""


def _fingerprint(problem: DesignProblem, signals: DesignSignals, settings: DescentSettings) -> str:
    """What the compiled gradient depends on (not the arguments: u, sigma, --with information)."""
    key = (problem.prior, problem.free, problem.target, problem.channels, problem.criterion,
           np.asarray(problem.times).tobytes(), problem.omega, problem.fit_phase, problem.e_max, signals.limits,
           settings.dt, settings.checkpoint)
    return hashlib.sha256(pickle.dumps(key)).hexdigest()


def make_criterion_gradient(problem: DesignProblem, signals: DesignSignals, settings: DescentSettings):
    """The compiled ``(coefficients, offset, u, theta0, sigma, prior_information) -> (criterion, gradient)``
    (gradient over the coefficients; ``offset``: `signals.DesignSignals.signals`')
    (kept in this process's cache, so a later start or task of the same problem reuses it)."""
    key = _fingerprint(problem, signals, settings)
    if key in _COMPILED:
        return _COMPILED[key]

    def crit(c, offset, u, theta0, sigma, prior_info):
        x, fc = signals.signals(c, offset)
        return design_criterion(problem, u, x, fc, sigma, prior_info, dt=settings.dt,
                                checkpoint=settings.checkpoint, theta0=theta0)

    fn = jax.jit(jax.value_and_grad(crit))
    args = (jnp.zeros(signals.n_coefficients), jnp.zeros((2, len(problem.times))), jnp.asarray(problem.prior_coords()),
            jnp.asarray(0.0), jnp.asarray(problem.sigma_vector()), jnp.asarray(problem.prior_information))
    _COMPILED[key] = fn.lower(*args).compile(compiler_options=COMPILER_OPTIONS)
    return _COMPILED[key]


def _fixed_arguments(problem: DesignProblem):
    return (jnp.asarray(problem.sigma_vector()), jnp.asarray(problem.prior_information))


def mean_score_function(problem: DesignProblem, signals: DesignSignals, settings: DescentSettings,
                        draws: np.ndarray | None, info_fn=None, ecc_fn=None) -> Callable:
    """``(coefficients, offset, known) -> mean criterion`` (plus the eccentricity penalty)
    over the prior at shaft angle 0 and the ``draws`` (coordinates, then the angle;
    `StartTask.draws`), by forward mode (`information.predict`); ``known``: (index, value)
    of a point whose score is known already (the gradient's own value), not evaluated again."""
    info_fn = make_information_function(problem, dt=settings.dt) if info_fn is None else info_fn
    points = judged_points(problem, draws)
    project = settings.project and problem.e_max is not None
    if project and ecc_fn is None:
        ecc_fn = make_eccentricity_function(problem, dt=settings.dt)

    def mean_score(c, offset, known=(None, None)) -> float:
        x, fc = (np.asarray(a) for a in signals.signals(jnp.asarray(c), jnp.asarray(offset)))
        if project:
            x_held = scale_to_limit(problem, x, fc, ecc_fn)[0]
            # the gradient's value is the unprojected test's: reuse it only where nothing moved
            known = known if np.array_equal(x_held, x) else (None, None)
            x = x_held
        return float(np.mean([known[1] if k == known[0] else
                              predict(problem, x, fc, info_fn=info_fn, u=u, theta0=float(th)).score
                              for k, (u, th) in enumerate(points)]))

    return mean_score


def judged_points(problem: DesignProblem, draws) -> list[tuple[np.ndarray, float]]:
    """(coordinates, shaft angle) of the prior at angle 0, then of each draw."""
    rows = [] if draws is None else [np.asarray(d, float) for d in draws]
    return [(problem.prior_coords(), 0.0)] + [(r[:-1], float(r[-1])) for r in rows]


def run_start(task: StartTask) -> StartResult:
    """One start of the descent (an executor's task; module level, so processes can run it)."""
    vg = make_criterion_gradient(task.problem, task.signals, task.settings)
    mean = (mean_score_function(task.problem, task.signals, task.settings, task.draws)
            if (task.draws is not None and len(task.draws)) or task.settings.project else None)
    return _descend(vg, _fixed_arguments(task.problem), task, None, time.perf_counter(), mean)


def start_points(signals: DesignSignals, settings: DescentSettings,
                 warm: Sequence[tuple] = ()) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``settings.starts`` (origin, coefficients, offset): the warm ones first, then random
    coefficients on a zero offset. A warm entry is (label, offset): zero coefficients on a
    reference's offset, or (label, coefficients, offset): e.g. a screened random draw."""
    zero = np.zeros(signals.n_coefficients)
    n_warm = settings.starts if settings.warm_starts is None else min(settings.warm_starts, settings.starts)
    points = []
    for entry in list(warm)[:n_warm]:
        label, coefficients, offset = (entry[0], zero, entry[1]) if len(entry) == 2 else entry
        points.append((label, np.asarray(coefficients, float), np.asarray(offset, float)))
    rng = np.random.default_rng(settings.seed)
    while len(points) < settings.starts:
        points.append(("random", signals.random_coefficients(rng, settings.start_scale),
                       np.zeros((2, signals.basis.matrix.shape[0]))))
    return points


def design_signals(problem: DesignProblem, signals: DesignSignals, settings: DescentSettings = DescentSettings(),
                   *, warm: Sequence[tuple] = (), executor=None,
                   on_iteration: Callable[[IterationRecord], None] | None = None,
                   progress: Callable[[str], None] | None = None, value_and_grad=None,
                   draws: np.ndarray | None = None, info_fn=None) -> DesignResult:
    """Gradient descent on the criterion from `start_points` (module docstring).

    ``warm``: (label, offset) or (label, coefficients, offset) starts, best first
    (`signals.DesignSignals.offset_of` the references, screened draws); ``executor``: runs the starts as tasks (`identification.engine`);
    None: here, one after the other, with ``on_iteration`` at every evaluation (with an
    executor it is called from the returned histories). ``value_and_grad`` may be a
    function from `make_criterion_gradient` compiled earlier for the same problem; ``draws``:
    (K, n_free + 1) coordinates of parameter sets, each with its shaft angle [rad] last
    (`StartTask.draws`), whose mean criterion, with the prior's at angle 0, the descent
    minimises (``DescentSettings.descent_draws``); ``info_fn``: the forward-mode
    information function (`information.make_information_function`) to evaluate that mean."""
    say = progress or (lambda s: None)
    t0 = time.perf_counter()
    if value_and_grad is None:
        say("compiling the criterion's gradient (reverse over forward mode through the simulation) ...")
        value_and_grad = make_criterion_gradient(problem, signals, settings)
    else:
        _COMPILED[_fingerprint(problem, signals, settings)] = value_and_grad
    compile_s = time.perf_counter() - t0
    say(f"compiled in {compile_s:.1f} s")
    draws = None if draws is None or not len(draws) else np.asarray(draws, float)
    tasks = [StartTask(problem, signals, settings, np.asarray(c, float), offset, k, origin, draws)
             for k, (origin, c, offset) in enumerate(start_points(signals, settings, warm))]
    mean = (None if draws is None and not settings.project
            else mean_score_function(problem, signals, settings, draws, info_fn))
    what = ("criterion" if draws is None
            else f"mean criterion (plus the penalty on |E|) over the prior and {len(draws)} draws")
    t1 = time.perf_counter()
    if executor is None:
        results = []
        for task in tasks:
            results.append(_descend(value_and_grad, _fixed_arguments(problem), task, on_iteration, t1, mean))
            say(f"start {task.index + 1}/{len(tasks)} (from {task.origin}): {what} {results[-1].criterion:.5g}")
    else:
        say(f"{len(tasks)} starts on {getattr(executor, 'name', 'an executor')} "
            f"({getattr(executor, 'workers', 1)} worker(s)) ...")
        results = list(executor.map(run_start, tasks))
        for r in results:
            for it, v in enumerate(r.history):
                if on_iteration is not None:
                    on_iteration(IterationRecord(r.index, it, v, float("nan"), time.perf_counter() - t1))
            say(f"start {r.index + 1}/{len(tasks)} (from {r.origin}): {what} {r.criterion:.5g}")
    finite = [r for r in results if np.isfinite(r.criterion)]
    if not finite:
        raise FloatingPointError("every start's criterion became NaN/inf (the simulation failed)")
    best = min(finite, key=lambda r: r.criterion)
    x, fc = (np.asarray(a) for a in signals.signals(jnp.asarray(best.coefficients), jnp.asarray(best.offset)))
    return DesignResult(best.coefficients, x, fc, best.criterion, best.index, tuple(results), compile_s,
                        time.perf_counter() - t1)


def _descend(value_and_grad, fixed, task: StartTask, on_iteration, t_start, mean_score=None) -> StartResult:
    """One start: Adam's moments, a step halved with a reset to the best point whenever
    the criterion overshoots (module docstring); keeps the best point seen.

    With draws (``task.draws``, ``mean_score``), the objective is the mean criterion over
    the prior and the draws: step k takes the gradient at parameter set k modulo their
    number (a stochastic gradient of the mean, cycled so that each set weighs alike), and
    the point is judged on the mean itself (``mean_score``, forward mode): the history,
    the best point and the backtracking are the mean's."""
    settings = task.settings
    adam = optax.scale_by_adam()
    c = jnp.asarray(task.coefficients)
    offset = jnp.asarray(task.offset)
    points = [(jnp.asarray(u), jnp.asarray(th))
              for u, th in judged_points(task.problem, task.draws if mean_score is not None else None)]
    state = adam.init(c)
    step = settings.learning_rate
    history = []
    best_c, best_v, best_g = np.asarray(c), np.inf, None
    for it in range(settings.iterations):
        k = it % len(points)
        v, g = value_and_grad(c, offset, *points[k], *fixed)
        v = float(v) if mean_score is None else mean_score(c, offset, (k, float(v)))
        history.append(v)
        finite = np.isfinite(v) and bool(jnp.all(jnp.isfinite(g)))
        if on_iteration is not None:
            on_iteration(IterationRecord(task.index, it, v, float(jnp.linalg.norm(g)) if finite else float("nan"),
                                         time.perf_counter() - t_start))
        if finite and v < best_v:
            best_c, best_v, best_g = np.asarray(c), v, g
        elif best_g is None:
            break  # the start itself is not finite: nothing to go back to
        elif not finite or v > best_v + settings.backtrack:
            step *= 0.5
            if step < settings.min_step_ratio * settings.learning_rate:
                break
            c, g = jnp.asarray(best_c), best_g
            state = adam.init(c)
        updates, state = adam.update(g, state)
        c = c - step * updates
    return StartResult(task.index, best_c, best_v, tuple(history), task.offset, task.origin)
