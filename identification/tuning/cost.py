"""The cost J of the gains: a differentiable score of the simulated closed-loop step.

`CostWeights` weighs the four terms; `CostScales` holds their normalisations;
`cost_terms` and `total_cost` score a trajectory; `objective` and `make_objective` give
J of the gains in log space, for one parameter set or aggregated (`aggregate`) over a
batch (`jax.vmap`); `forward_mode` differentiates it in forward mode.

The cost (all terms dimensionless, so that the weights are comparable)
---------------------------------------------------------------------
With the step DY = ``y_step``, the normalised error e_n = (Y_ref - Y) / DY and the
time scale t_min = |DY| / v_max (`min_travel_time`, the fastest possible travel):

* tracking, ITAE:  J_track = (1/t_min^2) integral t |e_n| dt, with the smooth
  |x| ~ sqrt(x^2 + eps^2) - eps (eps = 1e-4, so the gradient is finite at e = 0).
  An ideal response, travelling at v_max from t = 0 and stopping dead at Y_ref, scores
  1/6. ITAE rather than ISE: ISE weights the early error (which the saturation makes
  unavoidable) most and favours fast, ringing responses; the t-weight of ITAE puts the
  price on a slow or oscillating tail, i.e. on the settling time.
* overshoot:  J_os = (1/t_min) integral relu_s(o_n)^2 dt, o_n = (Y - Y_ref)/DY the
  normalised overshoot, relu_s(x) = softplus(beta x)/beta with beta = 200 (a corner
  0.5 % of the step wide), a smooth penalty that is zero without overshoot.
* control effort:  J_effort = (1/t_min) integral (X / X_max)^2 dt (X the saturated
  spool command; a bang-bang travel scores about 1).
* payload jerk:  J_jerk = (1/t_min) integral (Y''' / jerk_scale)^2 dt, with Y''' the
  jerk of the vector field along the trajectory (MODEL.md section 3), not a finite
  difference.

J = w_track J_track + w_overshoot J_os + w_effort J_effort + w_jerk J_jerk. The
integrals are trapezoid sums over the recorded samples (every ``sample_dt`` of the
`StepScenario`; `identification.tuning.scenario` says why 0.2 ms). The gains enter as
theta = (log k_p, log k_i), so that they stay positive and a step in theta is a
relative change of the gains. The saturation clip(., -X_max, X_max) of MODEL.md
section 3 stays in the loop (where it is active, that instant contributes no gradient
through k_p, k_i, which is the true derivative).

What the optimum looks like (nominal model, default weights, measured)
---------------------------------------------------------------------
Without a load the plant is an integrator (the pump's flow fills the actuator), so a
proportional law has no steady-state error and integral action only adds overshoot:
the optimum is on the boundary k_i -> 0 (L-BFGS stops at k_i ~ 1e-6 1/s, within
~1e-6 of the limit's cost) with k_p = 0.541 m/m, the gain at which the travel at
top speed ends without overshoot: a 10 mm step settles (2 %) in 0.174 s against the
0.165 s of the fastest possible travel, with no overshoot, where the seed's gains
overshoot by 76 % and do not settle within 2 s. Above k_p ~ 2 the loop limit-cycles
(valve and barrel lags), a cliff in the cost. With a 200 N load step the leakage needs
E != 0 at rest and the optimum is interior: k_p = 0.612, k_i = 1.5e-3 1/s.

Cost of the gradient
--------------------
With two gains, forward mode (`forward_mode`: the primal and both tangents in one
pass) costs little more than a forward run, 0.29 against 0.26 s (the 20,000-step loop
is latency-bound, so the batched tangents are nearly free), and stores no residuals;
reverse mode (`jax.grad` of `objective`) gives the same numbers in 0.80 s (2 s at
dt = 1e-4, 2-core CPU shared with other jobs, +-30 %).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from ieha_jax import Params, simulate

from .bounds import min_travel_time
from .scenario import StepScenario


@dataclasses.dataclass(frozen=True)
class CostWeights:
    """Weights of the cost terms (see the module docstring for the terms' definitions)."""

    track: float = 1.0
    """Weight of the ITAE tracking term (an ideal travel scores 1/6)."""
    overshoot: float = 100.0
    """Weight of the smooth overshoot penalty."""
    effort: float = 0.01
    """Weight of the control effort (mean square of X / X_max over t_min)."""
    jerk: float = 1.0
    """Weight of the payload jerk term."""
    jerk_scale: float = 1e4
    """Normalisation of the jerk [m/s^3]."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"the weight {f.name!r} must be a finite number >= 0, got {v!r}")
        if self.jerk_scale <= 0.0:
            raise ValueError(f"jerk_scale must be positive, got {self.jerk_scale}")

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    @classmethod
    def parse(cls, text: str) -> "CostWeights":
        """From ``"track=1,overshoot=100,jerk=0.01"`` (unspecified names keep their default)."""
        names = {f.name for f in dataclasses.fields(cls)}
        changes: dict[str, float] = {}
        for item in filter(None, (s.strip() for s in text.split(","))):
            if "=" not in item:
                raise ValueError(f"weights: expected NAME=VALUE, got {item!r}")
            key, value = (s.strip() for s in item.split("=", 1))
            if key not in names:
                raise ValueError(f"weights: unknown name {key!r}; the names are {', '.join(sorted(names))}")
            try:
                changes[key] = float(value)
            except ValueError:
                raise ValueError(f"weights: {key}={value!r} is not a number") from None
        return cls(**changes)


@dataclasses.dataclass(frozen=True)
class CostScales:
    """The fixed normalisations of the cost (plain floats, shared by a whole batch)."""

    y_step: float
    """Step DY [m]."""
    t_min: float
    """min_travel_time of the nominal model [s]."""
    X_max: float
    """Saturation of the command [m]."""

    @classmethod
    def for_scenario(cls, params: Params, scenario: StepScenario) -> "CostScales":
        return cls(float(scenario.y_step), min_travel_time(params, scenario.y_step),
                   float(params.X_max))


_ABS_EPS = 1e-4
_OS_BETA = 200.0


def _trapz(y, t):
    return jnp.sum(0.5 * (y[1:] + y[:-1]) * (t[1:] - t[:-1]))


def cost_terms(traj, scales: CostScales) -> dict[str, Any]:
    """The four dimensionless cost terms of a closed-loop trajectory (module docstring)."""
    t = traj.t
    e_n = (traj.inputs.Y_ref - traj.state.Y) / scales.y_step
    abs_e = jnp.sqrt(e_n * e_n + _ABS_EPS**2) - _ABS_EPS
    os = jax.nn.softplus(-_OS_BETA * e_n) / _OS_BETA
    tm = scales.t_min
    return {
        "track": _trapz(t * abs_e, t) / tm**2,
        "overshoot": _trapz(os * os, t) / tm,
        "effort": _trapz((traj.X / scales.X_max) ** 2, t) / tm,
        "jerk": _trapz(traj.jerk**2, t) / tm,  # divided by jerk_scale^2 in `total_cost`
    }


def total_cost(terms: dict[str, Any], weights: CostWeights):
    """The weighted sum J of the terms of `cost_terms`."""
    return (weights.track * terms["track"] + weights.overshoot * terms["overshoot"]
            + weights.effort * terms["effort"] + weights.jerk * terms["jerk"] / weights.jerk_scale**2)


def with_gains(params: Params, log_gains) -> Params:
    """``params`` with k_p = exp(theta[0]), k_i = exp(theta[1])."""
    return params.replace(k_p=jnp.exp(log_gains[0]), k_i=jnp.exp(log_gains[1]))


def simulate_step(params: Params, scenario: StepScenario):
    """The closed-loop `Trajectory` of a scenario (gains and X_max taken from ``params``)."""
    return simulate(scenario.inputs(params), params, dt=scenario.dt, method=scenario.method,
                    n_substeps=scenario.n_substeps, anti_windup=scenario.anti_windup)


def objective(log_gains, params: Params, scenario: StepScenario, weights: CostWeights,
              scales: CostScales):
    """J(theta) for one parameter set; ``inf`` where the simulation did not stay finite."""
    traj = simulate_step(with_gains(params, log_gains), scenario)
    J = total_cost(cost_terms(traj, scales), weights)
    return jnp.where(traj.finite, J, jnp.inf)


AGGREGATES = ("mean", "max", "logsumexp")


def aggregate(costs, how: str = "mean", temperature: float = 0.1):
    """Combine the costs of a batch of parameter sets.

    ``"mean"``: the average; ``"max"``: the worst case (its gradient is the worst set's);
    ``"logsumexp"``: the smooth worst case T log(mean exp(J / T)), between the mean
    (T -> inf) and the max (T -> 0), with T = ``temperature`` in units of J.
    """
    if how == "mean":
        return jnp.mean(costs)
    if how == "max":
        return jnp.max(costs)
    if how == "logsumexp":
        return temperature * (jax.nn.logsumexp(costs / temperature) - math.log(costs.shape[0]))
    raise ValueError(f"unknown aggregate {how!r}; choose one of {AGGREGATES}")


def batch_size(params: Params) -> int | None:
    """The leading batch size of a parameter set built by `sample_params` (None: unbatched)."""
    sizes = {np.shape(v)[0] for v in params.as_dict().values() if np.ndim(v) > 0}
    if not sizes:
        return None
    if len(sizes) > 1:
        raise ValueError(f"inconsistent batch sizes in the parameter set: {sorted(sizes)}")
    return sizes.pop()


def make_objective(params: Params, scenario: StepScenario, weights: CostWeights, *,
                   scales: CostScales | None = None, robust: str = "mean",
                   temperature: float = 0.1) -> Callable:
    """theta -> J, for one parameter set or, batched, aggregated over the batch by `jax.vmap`.

    ``params`` is a plain `Params` or a batch (fields with a leading axis N, as made by
    `sample_params`); a batch is evaluated with `jax.vmap` and combined by `aggregate`.
    The scales come from the nominal model (the batch's first member if not given).
    """
    n = batch_size(params)
    if scales is None:
        p0 = params if n is None else jax.tree_util.tree_map(lambda a: np.ravel(a)[0] if np.ndim(a) else a, params)
        scales = CostScales.for_scenario(p0, scenario)
    if n is None:
        return lambda lg: objective(lg, params, scenario, weights, scales)
    axes = Params(**{k: (0 if np.ndim(v) > 0 else None) for k, v in params.as_dict().items()},
                  mechanisms=params.mechanisms)

    def batched(lg):
        costs = jax.vmap(lambda p: objective(lg, p, scenario, weights, scales), in_axes=(axes,))(params)
        return aggregate(costs, robust, temperature)

    return batched


def forward_mode(fun: Callable) -> Callable:
    """``fun`` with its gradient computed in forward mode even under `jax.grad`.

    For the two gains a forward-mode Jacobian (the primal and two tangents of the scan
    in one pass, `jax.jvp` under `jax.vmap`) costs about one forward run against ~3.5 for
    reverse mode (measured: 0.30, 0.29 and 1.0 s for 2 s at dt = 1e-4 on a 2-core CPU),
    and it stores no residuals of the 20,000 implicit steps. The wrapper is a `jax.custom_vjp`, so that optimisers
    that call `jax.value_and_grad` (optax's line search) get forward mode. Only first
    derivatives are supported.
    """

    @jax.custom_vjp
    def f(x):
        return fun(x)

    def f_fwd(x):
        pushfwd = jax.vmap(lambda v: jax.jvp(fun, (x,), (v,)), out_axes=(None, 0))
        value, jac = pushfwd(jnp.eye(x.shape[0], dtype=x.dtype))
        return value, jac

    def f_bwd(jac, g):
        return (g * jac,)

    f.defvjp(f_fwd, f_bwd)
    return f


__all__ = [
    "AGGREGATES", "CostScales", "CostWeights", "aggregate", "batch_size", "cost_terms", "forward_mode",
    "make_objective", "objective", "simulate_step", "total_cost", "with_gains",
]
