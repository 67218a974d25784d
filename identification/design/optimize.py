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

Descent: optax's Adam on the coefficients, from ``starts`` random band-limited starts;
the best final criterion wins. Progress goes through a callback, never to the screen.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .information import INNER_DT, DesignProblem, design_criterion
from .signals import DesignSignals

COMPILER_OPTIONS = {"xla_backend_optimization_level": 0}
"""XLA options of the criterion's gradient: compile ~1 min instead of ~4 (module docstring)."""


@dataclasses.dataclass(frozen=True)
class DescentSettings:
    """Adam's step size (in coefficient units; s(t) has unit scale: the criterion curves
    sharply on the scale of 1e-2 in them, and 0.1 made the descent oscillate), the iterations per
    start, the number of starts and their seed, and the scale of the random starts."""

    learning_rate: float = 0.03
    iterations: int = 100
    starts: int = 1
    seed: int = 0
    start_scale: float = 1.5
    checkpoint: bool = False
    dt: float = INNER_DT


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
    """The criterion at every iteration (before the step), then at the end."""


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


def make_criterion_gradient(problem: DesignProblem, signals: DesignSignals, settings: DescentSettings):
    """The compiled ``(coefficients, u, sigma, prior_information) -> (criterion, gradient)``."""
    def crit(c, u, sigma, prior_info):
        x, fc = signals.signals(c)
        return design_criterion(problem, u, x, fc, sigma, prior_info, dt=settings.dt,
                                checkpoint=settings.checkpoint)

    fn = jax.jit(jax.value_and_grad(crit))
    args = (jnp.zeros(signals.n_coefficients), jnp.asarray(problem.prior_coords()),
            jnp.asarray(problem.sigma_vector()), jnp.asarray(problem.prior_information))
    return fn.lower(*args).compile(compiler_options=COMPILER_OPTIONS)


def design_signals(problem: DesignProblem, signals: DesignSignals, settings: DescentSettings = DescentSettings(),
                   *, on_iteration: Callable[[IterationRecord], None] | None = None,
                   progress: Callable[[str], None] | None = None, value_and_grad=None) -> DesignResult:
    """Gradient descent on the criterion from ``settings.starts`` random starts.

    ``value_and_grad`` may be a function from `make_criterion_gradient` compiled earlier
    for the same problem shape (tests reuse one)."""
    say = progress or (lambda s: None)
    t0 = time.perf_counter()
    if value_and_grad is None:
        say("compiling the criterion's gradient (reverse over forward mode through the simulation) ...")
        value_and_grad = make_criterion_gradient(problem, signals, settings)
    compile_s = time.perf_counter() - t0
    say(f"compiled in {compile_s:.1f} s")
    fixed = (jnp.asarray(problem.prior_coords()), jnp.asarray(problem.sigma_vector()),
             jnp.asarray(problem.prior_information))
    rng = np.random.default_rng(settings.seed)
    t1 = time.perf_counter()
    results = []
    for k in range(settings.starts):
        c0 = signals.random_coefficients(rng, settings.start_scale)
        results.append(_descend(value_and_grad, fixed, c0, k, settings, on_iteration, t1))
        say(f"start {k + 1}/{settings.starts}: criterion {results[-1].criterion:.5g}")
    finite = [r for r in results if np.isfinite(r.criterion)]
    if not finite:
        raise FloatingPointError("every start's criterion became NaN/inf (the simulation failed)")
    best = min(finite, key=lambda r: r.criterion)
    x, fc = (np.asarray(a) for a in signals.signals(jnp.asarray(best.coefficients)))
    return DesignResult(best.coefficients, x, fc, best.criterion, best.index, tuple(results), compile_s,
                        time.perf_counter() - t1)


def _descend(value_and_grad, fixed, c0, k, settings, on_iteration, t_start) -> StartResult:
    """One start: Adam for ``settings.iterations`` steps, keeping the best point seen."""
    # Cosine decay to a tenth: large early steps, then settling (a constant rate oscillated).
    schedule = optax.cosine_decay_schedule(settings.learning_rate, max(settings.iterations, 1), alpha=0.1)
    opt = optax.adam(schedule)
    c = jnp.asarray(c0)
    state = opt.init(c)
    history = []
    best_c, best_v = np.asarray(c), np.inf
    for it in range(settings.iterations + 1):
        v, g = value_and_grad(c, *fixed)
        v = float(v)
        history.append(v)
        if on_iteration is not None:
            on_iteration(IterationRecord(k, it, v, float(jnp.linalg.norm(g)), time.perf_counter() - t_start))
        if not np.isfinite(v) or not bool(jnp.all(jnp.isfinite(g))):
            break
        if v < best_v:
            best_c, best_v = np.asarray(c), v
        if it == settings.iterations:
            break
        updates, state = opt.update(g, state, c)
        c = optax.apply_updates(c, updates)
    return StartResult(k, best_c, best_v, tuple(history))
