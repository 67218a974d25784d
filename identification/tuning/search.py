"""Gradient tuning of the gains: L-BFGS or Adam on J(theta), theta = (log k_p, log k_i).

`iter_tuning` minimises an objective (`identification.tuning.cost.make_objective`),
yielding one `IterationRecord` per iteration and the `TuneResult` last; `tune_gains`
runs it to the end. Its steps, each named below:

1. set-up (`_set_up`): optax's L-BFGS (`optax.lbfgs`, zoom line search) or Adam with a
   cosine schedule, and J with its forward-mode gradient (`forward_mode`), compiled;
2. one optimiser step (`_Optimiser.update`), which also reports how many simulations
   it cost (L-BFGS: one per line-search trial);
3. the record of the new point (`_record`);
4. the stopping test (`_StopTest`): gradient or cost change below tolerance, off the
   k_i -> 0 plateau (below);
5. on the plateau, the escape (`_probe_larger_ki`) and a restart of L-BFGS.

The k_i -> 0 plateau
--------------------
In log space dJ/dlog k_i = k_i dJ/dk_i vanishes as k_i -> 0 whatever the slope dJ/dk_i:
a line search that overshoots towards small k_i lands on a plateau where both tests
(``gtol``, ``ftol``) would stop, although J still falls as k_i grows back (measured: the
load-step study stopped 0.9 % above Nelder-Mead at k_i = 6e-6). Both stops therefore
also require the bound condition of k_i >= 0 (Karush-Kuhn-Tucker) where k_i is far
below its natural scale (k_i < ki_scale / 100): the slope in natural units,
dJ/dk_i * ki_scale = dJ/dlog k_i * ki_scale / k_i, must not be below -gtol (J must not
ask for a larger k_i). At the boundary (no load: k_i -> 0 is optimal) dJ/dk_i is
positive and the usual tests end the run. On the plateau L-BFGS would crawl out by
itself (it did, in ~80 simulations, measured), so up to ``max_escapes`` times the run
probes k_i = ki_scale x (0.1, 0.01, 0.001) where that is 10x above the current k_i (one
simulation each) and restarts L-BFGS from the best probe that lowers J (an iteration
record of its own); when none does, the run stops.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Iterator

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .cost import forward_mode
from .scenario import SEED_GAINS


@dataclasses.dataclass(frozen=True)
class IterationRecord:
    """One iteration of the optimiser (what a progress line shows)."""

    iteration: int
    kp: float
    ki: float
    cost: float
    grad_norm: float
    """Infinity norm of dJ/dtheta, theta = (log k_p, log k_i)."""
    simulations: int
    """Cumulative number of objective evaluations (one closed-loop simulation each,
    with its forward-mode tangents)."""


@dataclasses.dataclass(frozen=True)
class TuneResult:
    kp: float
    ki: float
    cost_before: float
    cost_after: float
    history: tuple[IterationRecord, ...]
    simulations: int
    converged: bool
    reason: str
    """Why the optimiser stopped (gradient tolerance, cost tolerance, iteration limit...)."""
    finite: bool = True
    """False when a simulation of the run did not stay finite (the status, not an exception)."""


OPTIMIZERS = ("lbfgs", "adam")

def iter_tuning(fun: Callable, x0, *, optimizer: str = "lbfgs", max_iter: int = 60,
                gtol: float = 1e-5, ftol: float = 1e-6, patience: int = 3, ki_scale: float = 0.1,
                max_escapes: int = 2, learning_rate: float = 0.2, max_linesearch_steps: int = 16
                ) -> Iterator[IterationRecord | TuneResult]:
    """Minimise ``fun(theta)``, yielding an `IterationRecord` per iteration and the
    `TuneResult` last.

    Args:
      fun: theta -> J (e.g. `make_objective`); differentiated in forward mode
        (`forward_mode`).
      x0: starting log gains (log k_p, log k_i).
      optimizer: ``"lbfgs"`` (`optax.lbfgs`, memory 10, with its zoom line search; every
        line-search trial is one simulation) or ``"adam"`` (`optax.adam` with a cosine
        decay of the step from ``learning_rate`` over ``max_iter`` iterations; one
        simulation per iteration).
      max_iter: the iteration limit.
      gtol: stop when |dJ/dtheta|_inf < gtol: a 1 % change of either gain then changes J
        by less than gtol / 100 (at the k_i -> 0 boundary, J is within ~gtol of its limit).
      ftol: stop when the last ``patience`` iterations together lowered J by less than
        ftol (1 + |J|) (L-BFGS only: Adam's steps are not monotone).
      ki_scale: a typical integral gain [1/s] for the plateau test (default 0.1; the
        module docstring: both stops also require that J does not ask for a larger k_i).
      max_escapes: how many times the run may probe larger k_i off the plateau.

    The record of iteration 0 is the starting point. Every record is a plain-Python value
    (the caller prints; the library does not).

    Example:
      >>> from ieha_jax import Params
      >>> from identification import tuning as T
      >>> sc = T.StepScenario(y_step=2e-3, duration=0.2)
      >>> fun = T.make_objective(Params(), sc, T.CostWeights())
      >>> for rec in T.iter_tuning(fun, np.log(T.SEED_GAINS), max_iter=3):  # doctest: +SKIP
      ...     print(rec)
    """
    if optimizer not in OPTIMIZERS:
        raise ValueError(f"unknown optimizer {optimizer!r}; choose one of {OPTIMIZERS}")
    opt = _set_up(fun, optimizer, max_iter=max_iter, learning_rate=learning_rate,
                  max_linesearch_steps=max_linesearch_steps)
    stop = _StopTest(gtol=gtol, ftol=ftol, patience=patience, ki_scale=ki_scale,
                     monotone=optimizer == "lbfgs")
    x = jnp.asarray(x0, dtype=jnp.result_type(float))
    state = opt.init(x)
    value, grad = opt.value_and_grad(x)
    sims, it, escapes = 1, 0, 0
    v0 = float(value)
    rec = _record(0, x, value, grad, sims)
    best, costs = (rec.cost, x), [rec.cost]
    yield rec
    reason, converged, finite = f"iteration limit ({max_iter})", False, math.isfinite(v0)
    if not finite:
        reason, max_iter = "the simulation at the starting point did not stay finite", 0
    elif rec.grad_norm < gtol and not stop.on_plateau(rec, grad):
        reason, converged, max_iter = f"gradient below {gtol:g} at the start", True, 0
    while it < max_iter:
        it += 1
        x, state, value, grad, n_sims = opt.update(x, state, value, grad)
        sims += n_sims
        rec = _record(it, x, value, grad, sims)
        costs.append(rec.cost)
        yield rec
        if not math.isfinite(rec.cost):
            reason, finite = "a simulation did not stay finite", False
            break
        best = _lower(best, rec, x)
        stalled = stop.stalled(rec, costs)
        if stalled is not None and not stop.on_plateau(rec, grad):
            reason, converged = stalled, True
            break
        if stalled is None or optimizer != "lbfgs" or escapes >= max_escapes or it >= max_iter:
            continue
        # On the plateau: probe larger k_i (natural scale) and restart L-BFGS from the best.
        n_probes, probe = _probe_larger_ki(opt.value_and_grad, x, rec, ki_scale)
        sims, escapes = sims + n_probes, escapes + 1
        if probe is None:
            reason, converged = ("gradient or cost change below tolerance (probes of larger k_i "
                                 "did not lower the cost)"), True
            break
        x, value, grad = probe
        state = opt.init(x)
        it += 1
        rec = _record(it, x, value, grad, sims)
        costs.append(rec.cost)
        yield rec
        best = _lower(best, rec, x)
    cost, xb = best
    yield TuneResult(kp=float(jnp.exp(xb[0])), ki=float(jnp.exp(xb[1])), cost_before=v0,
                     cost_after=float(cost), history=(), simulations=sims, converged=converged,
                     reason=reason, finite=finite)


@dataclasses.dataclass(frozen=True)
class _Optimiser:
    """The compiled pieces of one run (`_set_up`)."""

    init: Callable
    """x -> the optimiser's state (optax's ``init``; also the L-BFGS restart)."""
    value_and_grad: Callable
    """x -> (J, dJ/dtheta), one simulation with its forward-mode tangents."""
    update: Callable
    """(x, state, J, dJ/dtheta) -> the same at the next iterate, and the number of
    simulations the step cost."""


def _set_up(fun: Callable, optimizer: str, *, max_iter: int, learning_rate: float,
            max_linesearch_steps: int) -> _Optimiser:
    """The optimiser of `iter_tuning` on ``fun``, differentiated in forward mode."""
    f = forward_mode(fun)
    if optimizer == "lbfgs":
        opt = optax.lbfgs(memory_size=10,
                          linesearch=optax.scale_by_zoom_linesearch(max_linesearch_steps=max_linesearch_steps))
    else:
        opt = optax.adam(optax.cosine_decay_schedule(learning_rate, max(1, max_iter), alpha=0.05))
    value_and_grad = jax.jit(jax.value_and_grad(f))

    @jax.jit
    def lbfgs_step(x, state, value, grad):
        updates, state = opt.update(grad, state, x, value=value, grad=grad, value_fn=f)
        x = optax.apply_updates(x, updates)
        # The line search leaves the value and gradient at the new point in the state.
        value = optax.tree_utils.tree_get(state, "value")
        grad = optax.tree_utils.tree_get(state, "grad")
        n_ls = optax.tree_utils.tree_get(state, "num_linesearch_steps")
        return x, state, value, grad, n_ls

    @jax.jit
    def adam_step(x, state, grad):
        updates, state = opt.update(grad, state, x)
        return optax.apply_updates(x, updates), state

    def lbfgs_update(x, state, value, grad):
        x, state, value, grad, n_ls = lbfgs_step(x, state, value, grad)
        return x, state, value, grad, int(n_ls)

    def adam_update(x, state, value, grad):
        x, state = adam_step(x, state, grad)
        value, grad = value_and_grad(x)
        return x, state, value, grad, 1

    return _Optimiser(init=opt.init, value_and_grad=value_and_grad,
                      update=lbfgs_update if optimizer == "lbfgs" else adam_update)


@dataclasses.dataclass(frozen=True)
class _StopTest:
    """The stopping rules of `iter_tuning` (its arguments; the plateau: module docstring)."""

    gtol: float
    ftol: float
    patience: int
    ki_scale: float
    monotone: bool
    """Whether the cost-decrease test applies (L-BFGS; Adam's steps are not monotone)."""

    def stalled(self, rec: IterationRecord, costs: list[float]) -> str | None:
        """Why the run could stop at ``rec`` (``costs``: every record's cost so far), None
        when neither the gradient nor the cost change is below its tolerance."""
        small_grad = rec.grad_norm < self.gtol
        flat = (self.monotone and rec.iteration >= self.patience
                and costs[-1 - self.patience] - rec.cost < self.ftol * (1.0 + abs(rec.cost)))
        if small_grad:
            return f"gradient below {self.gtol:g}"
        if flat:
            return f"cost decrease over {self.patience} iterations below {self.ftol:g} (relative)"
        return None

    def on_plateau(self, rec: IterationRecord, grad) -> bool:
        """k_i far below its natural scale, and J falls as k_i grows (dJ/dk_i ki_scale < -gtol)."""
        return rec.ki < 1e-2 * self.ki_scale and float(grad[1]) * self.ki_scale / rec.ki < -self.gtol


def _probe_larger_ki(value_and_grad: Callable, x, rec: IterationRecord, ki_scale: float):
    """J at k_i = ki_scale x (0.1, 0.01, 0.001) where that is 10x above the current k_i
    (k_p kept). Returns the number of probes (one simulation each) and the (x, J,
    dJ/dtheta) of the lowest probe below the current cost, None when none is below."""
    cands = [ki_scale * 10.0 ** -j for j in (1, 2, 3) if ki_scale * 10.0 ** -j > 10.0 * rec.ki]
    trials = [(xv, value_and_grad(xv)) for xv in
              (jnp.stack([x[0], jnp.log(jnp.asarray(k, x.dtype))]) for k in cands)]
    better = [(float(v), xv, v, g) for xv, (v, g) in trials if float(v) < rec.cost]
    if not better:
        return len(trials), None
    _, x, value, grad = min(better, key=lambda c: c[0])
    return len(trials), (x, value, grad)


def _lower(best: tuple, rec: IterationRecord, x) -> tuple:
    """The (cost, x) of the lowest cost seen, with ``rec`` at ``x``."""
    return (rec.cost, x) if rec.cost < best[0] else best


def _record(it, x, value, grad, sims) -> IterationRecord:
    g = np.asarray(grad, float)
    gn = float(np.max(np.abs(g))) if np.all(np.isfinite(g)) else math.inf
    return IterationRecord(iteration=it, kp=float(jnp.exp(x[0])), ki=float(jnp.exp(x[1])),
                           cost=float(value), grad_norm=gn, simulations=sims)


def tune_gains(fun: Callable, x0=None, *, callback: Callable[[IterationRecord], Any] | None = None,
               **options) -> TuneResult:
    """Run `iter_tuning` to the end; ``callback(record)`` after each iteration.

    ``x0`` defaults to the seed's gains, log(0.01), log(0.3). Returns the `TuneResult`
    with the whole history; its gains are those of the lowest cost seen.
    """
    if x0 is None:
        x0 = np.log(np.asarray(SEED_GAINS))
    history = []
    for item in iter_tuning(fun, x0, **options):
        if isinstance(item, TuneResult):
            return dataclasses.replace(item, history=tuple(history))
        history.append(item)
        if callback is not None:
            callback(item)
    raise AssertionError("iter_tuning ended without a result")  # pragma: no cover




__all__ = ["OPTIMIZERS", "IterationRecord", "TuneResult", "iter_tuning", "tune_gains"]
