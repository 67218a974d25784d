"""Evaluating gains on the tuning scenario: the seed's and the tuned gains on the nominal
model, and on every parameter set drawn from a fit's covariance (``ieha tune``).

The cost is the one of `identification.tuning` (MODEL.md section 3 for the closed loop,
seed section 3.3 for the seed's gains k_p = 0.01 m/m, k_i = 0.3 1/s). Nothing here
prints or writes: `identification.cli.tune` reports the results and
`identification.report.tune` turns them into files.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from ieha_jax import Params

from . import (SEED_GAINS, CostScales, CostWeights, StepScenario, cost_terms, make_objective, simulate_step,
               step_metrics, total_cost, trajectory_metrics, with_gains)

SEED_XMAX_VARIANTS = (("seed", None), ("seed_xmax_1mm", 1e-3), ("seed_xmax_1.5mm", 1.5e-3))
"""The seed's gains are scored at the run's X_max and at the seed's two saturations (its
Figs. 7 and 8: X_max = 1 and 1.5 mm); None: the run's X_max. A variant equal to the
run's X_max is not repeated."""


@dataclasses.dataclass(frozen=True)
class GainsRun:
    """One set of gains simulated on the nominal model."""

    label: str
    """``"seed"``, ``"seed_xmax_1mm"``, ``"seed_xmax_1.5mm"`` or ``"tuned"``."""
    X_max: float
    """Saturation of the valve command [m] of this run."""
    trajectory: Any
    """The closed-loop `ieha_jax.Trajectory`."""
    cost: float
    """The objective J (with a parameter batch: the batch's aggregate); inf if not finite."""
    metrics: dict[str, float]
    """`trajectory_metrics` of the run (empty when the simulation did not stay finite)."""

    @property
    def finite(self) -> bool:
        """Whether the simulation stayed finite (MODEL.md: status, not exceptions)."""
        return bool(self.trajectory.finite)


@dataclasses.dataclass(frozen=True)
class SetResponses:
    """One set of gains on every drawn parameter set (arrays with the set on axis 0)."""

    cost: np.ndarray
    """J of each set, shape (N,)."""
    Y: np.ndarray
    """Position Y(t) [m] of each set, shape (N, samples)."""
    finite: np.ndarray
    """Whether each simulation stayed finite, shape (N,)."""
    metrics: list[dict[str, float]]
    """`step_metrics` of each set, up to the force step."""


@dataclasses.dataclass(frozen=True)
class RobustSpread:
    """The seed's and the tuned gains on every drawn parameter set."""

    t: np.ndarray
    """Sample times [s]."""
    seed: SetResponses
    tuned: SetResponses


def nominal_evaluator(scenario: StepScenario, weights: CostWeights, scales: CostScales) -> Callable:
    """A jitted ``params -> (trajectory, J)``, J = inf where the simulation did not stay finite.

    One compiled evaluator serves every nominal run (seed, X_max variants, tuned): the
    gains and X_max are traced leaves of `Params`, so it compiles once.
    """

    @jax.jit
    def evaluate(p):
        tr = simulate_step(p, scenario)
        J = total_cost(cost_terms(tr, scales), weights)
        return tr, jnp.where(tr.finite, J, jnp.inf)

    return evaluate


def robust_cost_function(scenario: StepScenario, weights: CostWeights, scales: CostScales,
                         aggregate: str) -> Callable:
    """A jitted ``(batch, log_gains) -> J``: the cost aggregated over a parameter batch
    (`make_objective` with ``robust=aggregate``); the batch is an argument, so that the
    seed's X_max variants of the batch reuse the compiled program."""
    return jax.jit(lambda b, lg: make_objective(b, scenario, weights, scales=scales, robust=aggregate)(lg))


def objective_function(params: Params, scenario: StepScenario, weights: CostWeights, scales: CostScales,
                       batch: Params | None, robust_cost: Callable | None) -> Callable:
    """log_gains -> J: on the nominal model, or with a batch its aggregate (`robust_cost`)."""
    if batch is None:
        return make_objective(params, scenario, weights, scales=scales)
    return lambda lg: robust_cost(batch, lg)


def seed_runs(params: Params, scenario: StepScenario, evaluate: Callable, *, batch: Params | None = None,
              robust_cost: Callable | None = None) -> dict[str, GainsRun]:
    """The seed's gains at each X_max of `SEED_XMAX_VARIANTS`, in that order.

    ``params`` carries the seed's gains. With a batch, the cost of each variant is the
    batch's aggregate (`robust_cost`) and the trajectory the nominal model's. Stops after
    the first run that did not stay finite (the last entry then has ``finite`` False).
    """
    runs = {}
    seed_x = jnp.asarray(np.log(np.asarray(SEED_GAINS)))
    for label, xmax in SEED_XMAX_VARIANTS:
        xmax = float(params.X_max) if xmax is None else xmax
        if label != "seed" and math.isclose(xmax, float(params.X_max)):
            continue
        tr, cost = evaluate(params.replace(X_max=xmax))
        if not bool(tr.finite):
            runs[label] = GainsRun(label, xmax, tr, float(cost), {})
            break
        if batch is not None:
            cost = robust_cost(batch.replace(X_max=xmax), seed_x)
        runs[label] = GainsRun(label, xmax, tr, float(cost), trajectory_metrics(tr, scenario))
    return runs


def tuned_run(params: Params, scenario: StepScenario, evaluate: Callable, kp: float, ki: float) -> GainsRun:
    """The tuned gains on the nominal model (cost: the nominal model's, also with a batch)."""
    tr, cost = evaluate(params.replace(k_p=kp, k_i=ki))
    metrics = trajectory_metrics(tr, scenario) if bool(tr.finite) else {}
    return GainsRun("tuned", float(params.X_max), tr, float(cost), metrics)


def robust_spread(batch: Params, scenario: StepScenario, weights: CostWeights, scales: CostScales,
                  tuned_gains: tuple[float, float]) -> RobustSpread:
    """Costs and step responses of the seed's and the tuned gains on every parameter set
    (one `jax.vmap` over the batch; metrics up to the force step)."""

    def one(p, lg):
        p = with_gains(p, lg)
        tr = simulate_step(p, scenario)
        J = total_cost(cost_terms(tr, scales), weights)
        return J, tr.state.Y, tr.finite

    axes = type(batch)(**{k: (0 if np.ndim(v) > 0 else None) for k, v in batch.as_dict().items()},
                       mechanisms=batch.mechanisms)
    f = jax.jit(jax.vmap(one, in_axes=(axes, None)))
    t = scenario.times()
    responses = {}
    for label, gains in (("seed", SEED_GAINS), ("tuned", tuned_gains)):
        J, Y, fin = f(batch, jnp.log(jnp.asarray(gains)))
        Y = np.asarray(Y)
        ms = [step_metrics(t, Y[i], scenario.y_step, t_end=min(scenario.t_force, scenario.duration))
              for i in range(Y.shape[0])]
        responses[label] = SetResponses(cost=np.asarray(J), Y=Y, finite=np.asarray(fin), metrics=ms)
    return RobustSpread(t=t, **responses)
