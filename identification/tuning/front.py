"""The front of settling time against peak payload jerk: one full tuning per jerk limit.

`tune_front` tunes a `MoveProblem` (gains and reference shape, `identification.tuning.motion`)
at each of a list of jerk limits (`jerk_limits`: geometric between two values), each a
full tuning from the start of `initial_theta` for its limit (independent tunings: a warm
start from the previous point's optimum was tried and measured worse, the neighbour's
optimum is a stall point at the next limit: 209 ms at both 150 and 317 m/s^3 against
194 ms from the cold start), and measures the tuned move on the nominal model
(`move_metrics`). `nelder_mead_move` is the derivative-free baseline on the same objective.

Bounds (`reach_time_bound`): no motion that starts at rest with a speed of at most
v_top and a jerk of at most J reaches 98 % of the move D sooner than

    t_J = 0.98 D / v_top + sqrt(v_top / J)

(the velocity rises fastest with a jerk of +J then -J for sqrt(v_top / J) each, covering
v_top sqrt(v_top / J) meanwhile), a lower bound on its 2 % settling time: the
jerk-limited minimum time of the reference. The plant adds its own bound, the bang-bang
travel of `identification.tuning.bounds` (168 ms for the nominal 10 mm move), which
does not depend on J.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from ieha_jax import Params

from .bounds import top_speed
from .cost import CostScales
from .metrics import step_metrics
from .motion import MoveProblem, initial_theta, make_move_objective, simulate_move
from .move_search import MoveTuneResult, tune_move


@dataclasses.dataclass(frozen=True)
class MovePoint:
    """One tuned move: the gains, the reference's shape and the measured response."""

    jerk_limit: float | None
    """The limit the point was tuned at [m/s^3] (None: none)."""
    kind: str
    k_p: float
    k_i: float
    k_ff: float
    shape: tuple[float, ...]
    """The reference's SI shape parameters (`identification.tuning.reference.SHAPE_NAMES`)."""
    metrics: dict[str, float]
    """`move_metrics` on the nominal model."""
    result: MoveTuneResult
    trajectory: Any
    """The nominal closed-loop `ieha_jax.Trajectory`."""
    wall_s: float = 0.0

    @property
    def settling_time(self) -> float:
        return self.metrics["settling_time"]

    @property
    def peak_jerk(self) -> float:
        return self.metrics["peak_jerk"]


def jerk_limits(n: int, lo: float, hi: float) -> list[float]:
    """``n`` jerk limits [m/s^3], geometric from ``lo`` to ``hi`` (``lo`` alone for n = 1)."""
    if n < 1 or not (0 < lo <= hi):
        raise ValueError(f"need n >= 1 and 0 < lo <= hi, got n={n}, lo={lo}, hi={hi}")
    return [float(lo)] if n == 1 else [float(v) for v in np.geomspace(lo, hi, n)]


def reach_time_bound(move: float, v_top: float, jerk_max: float) -> float:
    """t_J [s] of the module docstring: the earliest a motion from rest at speed <= v_top
    and jerk <= J reaches 98 % of ``move``."""
    d = 0.98 * abs(move)
    T = math.sqrt(v_top / jerk_max)
    if d >= v_top * T:
        return d / v_top + T

    def covered(t):  # jerk +J on [0, T], -J on [T, 2T]
        if t <= T:
            return jerk_max * t**3 / 6.0
        s = t - T
        return jerk_max * (T**3 / 6.0 + T**2 * s / 2.0 + T * s**2 / 2.0 - s**3 / 6.0)

    lo, hi = 0.0, 2.0 * T
    for _ in range(80):  # bisection: covered() increases
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if covered(mid) < d else (lo, mid)
    return hi


def move_metrics(traj, problem: MoveProblem) -> dict[str, float]:
    """`step_metrics` of a move over the whole record (a force step during the move counts
    as part of it): settling time to 2 % of D, overshoot, peak |jerk|, peak |X|..."""
    return step_metrics(np.asarray(traj.t), np.asarray(traj.state.Y), problem.scenario.y_step,
                        jerk=np.asarray(traj.jerk), X=np.asarray(traj.X))


EVAL_DT = 1e-5
"""Integration step of the stated metrics [s]. The tuning runs at dt = 1e-4 s, which damps
the barrel's contact with its end stop (~1.7 kHz, k_stop = 1e7 N/m on m_e = 0.09 kg):
measured at 200 m/s^3, a point tuned to a peak jerk of 191 m/s^3 at dt = 1e-4 s had 413
in the Radau replay. The points are therefore measured at dt = 1e-5 s (10 sub-steps a
sample), on the same sample grid and reference."""


def evaluation_problem(problem: MoveProblem) -> MoveProblem:
    """The problem with the integration step of the stated metrics (`EVAL_DT`)."""
    sc = problem.scenario
    return dataclasses.replace(problem, scenario=sc.replace(dt=min(sc.dt, EVAL_DT)))


def evaluate_move(theta, params: Params, problem: MoveProblem, simulate_fn: Callable | None = None):
    """(trajectory, metrics) of theta on ``params`` (the nominal model) at `EVAL_DT`;
    ``simulate_fn``: a jitted theta -> trajectory of `evaluation_problem` to reuse."""
    ev = evaluation_problem(problem)
    traj = (simulate_fn or jax.jit(lambda th: simulate_move(th, params, ev)))(jnp.asarray(theta))
    return traj, (move_metrics(traj, problem) if bool(traj.finite) else {})


def point_from_theta(theta, params: Params, problem: MoveProblem, result: MoveTuneResult,
                     simulate_fn: Callable | None = None, wall_s: float = 0.0) -> MovePoint:
    k_p, k_i, k_ff, shape = problem.split(jnp.asarray(theta))
    traj, metrics = evaluate_move(theta, params, problem, simulate_fn)
    return MovePoint(problem.jerk_max, problem.kind, float(k_p), float(k_i), float(k_ff),
                     tuple(float(s) for s in np.asarray(shape)), metrics, result, traj, wall_s)


def tune_front(params: Params, problem: MoveProblem, limits: list[float], *, batch: Params | None = None,
               robust: str = "mean", scales: CostScales | None = None, callback: Callable | None = None,
               **options) -> list[MovePoint]:
    """One full tuning of ``problem`` per jerk limit (`tune_move` options in ``options``);
    ``callback(limit, iteration_record)`` per iteration. The points are evaluated on the
    nominal ``params``; with ``batch`` the objective is the batch's aggregate."""
    import time

    scales = scales or CostScales.for_scenario(params, problem.scenario)
    # One objective with the limit as its argument, one simulation: compiled once.
    limited = dataclasses.replace(problem, jerk_max=float(limits[0]))
    fun = make_move_objective(params if batch is None else batch, limited, scales=scales, robust=robust,
                              limit_argument=True)
    sim = jax.jit(lambda th: simulate_move(th, params, evaluation_problem(limited)))
    points = []
    for J in limits:
        prob = dataclasses.replace(problem, jerk_max=float(J))
        t0 = time.time()
        cb = None if callback is None else (lambda rec, J=J: callback(J, rec))
        res = tune_move(fun, initial_theta(prob, params), args=(float(J),), callback=cb, **options)
        points.append(point_from_theta(res.theta, params, prob, res, sim, time.time() - t0))
    return points


@dataclasses.dataclass(frozen=True)
class MoveBaseline:
    """Nelder-Mead on a move's objective (forward runs only)."""

    jerk_limit: float | None
    theta: np.ndarray
    cost: float
    simulations: int
    wall_s: float
    metrics: dict[str, float]


@functools.lru_cache(maxsize=8)
def _forward_objective(params: Params, problem: MoveProblem, scales: CostScales):
    """The jitted (theta, jerk_max) -> J of a problem (its limit's value aside): compiled
    once for all the limits of a baseline."""
    return jax.jit(make_move_objective(params, problem, scales=scales, limit_argument=True))


def nelder_mead_move(params: Params, problem: MoveProblem, *, x0=None, max_evals: int = 600,
                     xatol: float = 1e-3, fatol: float = 1e-6, scales: CostScales | None = None) -> MoveBaseline:
    """scipy's Nelder-Mead on the same theta and objective as `tune_front`, from the same
    start; stops at ``max_evals`` simulations or when the simplex is smaller than ``xatol``
    and its costs differ by less than ``fatol``. scipy is a development dependency."""
    import time

    from scipy.optimize import minimize  # lazy: dev/test-only dependency

    scales = scales or CostScales.for_scenario(params, problem.scenario)
    x0 = initial_theta(problem, params) if x0 is None else np.asarray(x0, float)
    count = [0]
    if problem.jerk_max is None:
        f = jax.jit(make_move_objective(params, problem, scales=scales))
    else:
        base = dataclasses.replace(problem, jerk_max=1.0)
        try:
            shared = _forward_objective(params, base, scales)
        except TypeError:  # parameters with array leaves are not hashable: compile for this call
            shared = jax.jit(make_move_objective(params, base, scales=scales, limit_argument=True))
        limit = jnp.asarray(problem.jerk_max)
        f = lambda th: shared(th, limit)  # noqa: E731

    def g(x):
        count[0] += 1
        v = float(f(jnp.asarray(x)))
        return v if math.isfinite(v) else 1e30

    t0 = time.time()
    res = minimize(g, x0, method="Nelder-Mead", options=dict(xatol=xatol, fatol=fatol, maxfev=max_evals))
    wall = time.time() - t0
    _, metrics = evaluate_move(res.x, params, problem)
    return MoveBaseline(problem.jerk_max, np.asarray(res.x), float(res.fun), count[0], wall, metrics)


def front_top_speed(params: Params, problem: MoveProblem) -> float:
    """v_top of the move's bound [m/s] (no load: the front's bound is for the free move)."""
    return top_speed(params, 0.0)


__all__ = ["MoveBaseline", "MovePoint", "evaluate_move", "front_top_speed", "jerk_limits", "move_metrics",
           "nelder_mead_move", "point_from_theta", "reach_time_bound", "tune_front"]
