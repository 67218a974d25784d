"""The gains (k_p, k_i, k_ff) and the reference's shape tuned together on a move.

A `MoveProblem` is a move of D = ``scenario.y_step`` along a reference of one kind
(`identification.tuning.reference`), with an optional limit on the peak payload jerk.
Its tuned coordinates theta are the logs of the gains and of the shape's parameters:

* ``step``: theta = (log k_p, log k_i), k_ff = 0 (a step has no slope; the v1 tuning);
* ``minjerk`` / ``scurve``: theta = (log k_p, log k_i, log k_ff, log shape...).

The cost (dimensionless; `identification.tuning.cost` for the shared terms)
----------------------------------------------------------------------------
The error is taken against the move's target D, not against the moving reference: a
slow reference tracked perfectly must still pay for its slowness. With e_n = (D - Y)/D:
ITAE of e_n, the smooth overshoot penalty, the control effort and the integral of the
squared jerk as in `cost_terms` (same weights, `CostWeights`); and, with a limit
``jerk_max`` J, the smooth constraint

    J_peak = w_peak * relu_s(smax|Y'''| / J - 1)^2,
    smax|Y'''| = tau * log(sum_k exp(|Y'''_k| / tau)),  tau = J / 100,

a log-sum-exp (smooth) maximum over the samples, never below the true maximum and at
most tau log(n) above it (the peak's neighbours share it: in practice a few tau), and
relu_s(x) = softplus(beta x) / beta with beta = 100 (a corner 1 % of J wide).
w_peak = 1e3 by default: a 1 % excess costs 0.1, about half the ITAE of an ideal travel.

With a jerk limit, an end-stop margin joins it, w_peak (1/t_min) integral
relu_s(|E| / E_max - 0.97)^2 dt: the barrel's contact with its stop (~1.7 kHz) is damped
by the tuning's 1e-4 s step, so its jerk is invisible to the limit there (measured: a
point tuned to 127 m/s^3 at dt = 1e-4 s had 291 at 1e-5 s and in the Radau replay, its
reference at 1.01 v_top with the barrel on the stop); keeping |E| below 97 % of E_max
keeps the tuned jerk the true one.

Counting: each evaluation of the objective is one closed-loop simulation (its
forward-mode tangents ride along).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ieha_jax import Params, PiecewiseLinearInputs, simulate

from .bounds import top_speed
from .cost import CostScales, CostWeights, aggregate, batch_size
from .reference import SHAPE_NAMES, initial_shape, reference_samples, shape_from_theta, shape_theta
from .scenario import StepScenario

_ABS_EPS = 1e-4
_OS_BETA = 200.0
_PEAK_BETA = 100.0
_JERK_EPS = 1e-3  # smooth |jerk| = sqrt(j^2 + eps^2) - eps [m/s^3]
_STOP_MARGIN = 0.97  # |E| / E_max above which the end-stop margin term acts


@dataclasses.dataclass(frozen=True)
class MoveProblem:
    """A move to tune: the scenario (move D, duration, force, grid), the reference's kind
    and the jerk limit; plain Python values (static under `jit`)."""

    scenario: StepScenario
    """The move D = ``scenario.y_step`` and its grid, force and integration step."""
    kind: str = "step"
    """``"step"``, ``"minjerk"`` or ``"scurve"`` (`identification.tuning.reference`)."""
    jerk_max: float | None = None
    """Limit on the peak payload jerk [m/s^3] (a smooth penalty); None: no limit."""
    weights: CostWeights = CostWeights()
    peak_weight: float = 1e3
    """w_peak of the jerk limit (module docstring)."""

    def __post_init__(self):
        if self.kind not in SHAPE_NAMES:
            raise ValueError(f"unknown reference {self.kind!r}; choose one of {', '.join(SHAPE_NAMES)}")
        if self.jerk_max is not None and not (math.isfinite(self.jerk_max) and self.jerk_max > 0):
            raise ValueError(f"the jerk limit must be a positive number, got {self.jerk_max}")

    @property
    def n_gains(self) -> int:
        """How many gains are tuned: (k_p, k_i) for a step, (k_p, k_i, k_ff) otherwise."""
        return 2 if self.kind == "step" else 3

    @property
    def n_theta(self) -> int:
        return self.n_gains + len(SHAPE_NAMES[self.kind])

    def split(self, theta):
        """(k_p, k_i, k_ff, shape) from theta (traceable)."""
        g = jnp.exp(theta[:self.n_gains])
        k_ff = g[2] if self.n_gains == 3 else jnp.zeros((), g.dtype)
        return g[0], g[1], k_ff, shape_from_theta(self.kind, theta[self.n_gains:])

    def theta(self, k_p: float, k_i: float, k_ff: float, shape) -> np.ndarray:
        """theta from the gains and the SI shape (k_ff ignored for a step)."""
        gains = [k_p, k_i] + ([k_ff] if self.n_gains == 3 else [])
        return np.concatenate([np.log(np.asarray(gains, float)), shape_theta(self.kind, shape)])

    def reference(self, shape):
        """Y_ref at the scenario's samples [m]."""
        return reference_samples(self.kind, shape, jnp.asarray(self.scenario.times()), self.scenario.y_step)

    def inputs(self, params: Params, shape) -> PiecewiseLinearInputs:
        sc = self.scenario
        return PiecewiseLinearInputs.closed_loop(jnp.asarray(sc.times()), Y_ref=self.reference(shape),
                                                 F_c=jnp.asarray(sc.force_samples()), omega=params.omega)


def ideal_feedforward(params: Params) -> float:
    """k_ff of an ideal plant [s]: S_v / (2 N_p S_p n eta_fill) (MODEL.md section 3)."""
    return float(params.E_max) / top_speed(params)


def initial_theta(problem: MoveProblem, params: Params, kp: float = 0.5, ki: float = 1e-3) -> np.ndarray:
    """Where the tuning of a move starts: k_p near today's step-tuned gain, a small k_i,
    the ideal feedforward, and the shape of `initial_shape` for the jerk limit."""
    sc = problem.scenario
    shape = initial_shape(problem.kind, sc.y_step, top_speed(params, 0.0), problem.jerk_max)
    return problem.theta(kp, ki, ideal_feedforward(params), shape)


def simulate_move(theta, params: Params, problem: MoveProblem):
    """The closed-loop `Trajectory` of the move for theta (gains and shape)."""
    k_p, k_i, k_ff, shape = problem.split(theta)
    p = params.replace(k_p=k_p, k_i=k_i, k_ff=k_ff)
    sc = problem.scenario
    return simulate(problem.inputs(p, shape), p, dt=sc.dt, method=sc.method, n_substeps=sc.n_substeps,
                    anti_windup=sc.anti_windup)


def _trapz(y, t):
    return jnp.sum(0.5 * (y[1:] + y[:-1]) * (t[1:] - t[:-1]))


def smooth_peak(values, tau):
    """tau log(sum exp(|v| / tau)): a smooth maximum of |v|, >= max |v| (module docstring)."""
    a = jnp.sqrt(values * values + _JERK_EPS**2) - _JERK_EPS
    return tau * jax.nn.logsumexp(a / tau)


def move_cost_terms(traj, scales: CostScales, jerk_max: float | None, E_max=None) -> dict:
    """The cost terms of a move (module docstring): errors against the target D; with a
    jerk limit and ``E_max`` [m], also the end-stop margin."""
    t = traj.t
    e_n = (scales.y_step - traj.state.Y) / scales.y_step
    abs_e = jnp.sqrt(e_n * e_n + _ABS_EPS**2) - _ABS_EPS
    os = jax.nn.softplus(-_OS_BETA * e_n) / _OS_BETA
    tm = scales.t_min
    terms = {
        "track": _trapz(t * abs_e, t) / tm**2,
        "overshoot": _trapz(os * os, t) / tm,
        "effort": _trapz((traj.X / scales.X_max) ** 2, t) / tm,
        "jerk": _trapz(traj.jerk**2, t) / tm,
    }
    if jerk_max is not None:
        excess = smooth_peak(traj.jerk, 0.01 * jerk_max) / jerk_max - 1.0
        terms["peak"] = (jax.nn.softplus(_PEAK_BETA * excess) / _PEAK_BETA) ** 2
        if E_max is not None:
            over = jnp.abs(traj.state.E) / E_max - _STOP_MARGIN
            terms["stop"] = _trapz((jax.nn.softplus(_PEAK_BETA * over) / _PEAK_BETA) ** 2, t) / tm
    return terms


def move_total(terms: dict, problem: MoveProblem):
    w = problem.weights
    J = (w.track * terms["track"] + w.overshoot * terms["overshoot"] + w.effort * terms["effort"]
         + w.jerk * terms["jerk"] / w.jerk_scale**2)
    if "peak" in terms:
        J = J + problem.peak_weight * terms["peak"]
    if "stop" in terms:
        J = J + problem.peak_weight * terms["stop"]
    return J


def move_objective(theta, params: Params, problem: MoveProblem, scales: CostScales, jerk_max=None):
    """J(theta) for one parameter set; ``inf`` where the simulation did not stay finite.

    ``jerk_max``: the limit's value (may be traced), default ``problem.jerk_max``; whether
    there is a limit at all is ``problem.jerk_max is not None`` (static)."""
    traj = simulate_move(theta, params, problem)
    limit = None if problem.jerk_max is None else (problem.jerk_max if jerk_max is None else jerk_max)
    J = move_total(move_cost_terms(traj, scales, limit, params.E_max), problem)
    return jnp.where(traj.finite, J, jnp.inf)


def make_move_objective(params: Params, problem: MoveProblem, *, scales: CostScales | None = None,
                        robust: str = "mean", temperature: float = 0.1, limit_argument: bool = False) -> Callable:
    """theta -> J, for one parameter set or a batch (`jax.vmap`, combined by `aggregate`),
    as `identification.tuning.cost.make_objective`.

    ``limit_argument``: return (theta, jerk_max) -> J instead, the limit's value an
    argument (one compiled program for a whole front; ``problem.jerk_max`` must not be None)."""
    if limit_argument:
        if problem.jerk_max is None:
            raise ValueError("limit_argument needs a problem with a jerk limit")
        return _objective(params, problem, scales, robust, temperature)
    g = _objective(params, problem, scales, robust, temperature)
    return lambda th: g(th, None)


def _objective(params, problem, scales, robust, temperature) -> Callable:
    """(theta, jerk_max or None) -> J."""
    n = batch_size(params)
    if scales is None:
        p0 = params if n is None else jax.tree_util.tree_map(lambda a: np.ravel(a)[0] if np.ndim(a) else a, params)
        scales = CostScales.for_scenario(p0, problem.scenario)
    if n is None:
        return lambda th, jmax: move_objective(th, params, problem, scales, jmax)
    axes = Params(**{k: (0 if np.ndim(v) > 0 else None) for k, v in params.as_dict().items()},
                  mechanisms=params.mechanisms)

    def batched(th, jmax):
        costs = jax.vmap(lambda p: move_objective(th, p, problem, scales, jmax), in_axes=(axes,))(params)
        return aggregate(costs, robust, temperature)

    return batched


__all__ = ["MoveProblem", "ideal_feedforward", "initial_theta", "make_move_objective", "move_cost_terms",
           "move_objective", "move_total", "simulate_move", "smooth_peak"]
