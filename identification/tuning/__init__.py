"""PI gain tuning on the closed-loop simulation (seed section 3.3, MODEL.md section 3).

The public names of the tuning capability, from the modules that hold them (imports run
one way, down this list):

* `scenario`: `StepScenario`, the closed-loop step (and force step) the gains are
  tuned on; the seed's gains; the time-step study (`DT_STUDY`);
* `metrics`: rise time, settling time, overshoot... of a response (`step_metrics`);
* `bounds`: the fastest possible travel, which no controller can beat (`travel_bounds`);
* `cost`: the differentiable cost J of the gains (`make_objective`; its module docstring
  defines J), batched over parameter sets, and its forward-mode gradient;
* `search`: gradient tuning, L-BFGS or Adam with a stopping test (`tune_gains`);
* `baselines`: the grid search and Nelder-Mead on the same objective;
* `reference`: the motion references of a move (step, minimum-jerk, jerk-limited S-curve);
* `motion`: the gains (k_p, k_i, k_ff) and the reference's shape tuned together on a
  move (`MoveProblem`), with a smooth limit on the peak payload jerk;
* `move_search`: L-BFGS on a move's objective (`tune_move`);
* `front`: the front of settling time against peak jerk, one tuning per jerk limit
  (`tune_front`), its bounds and the Nelder-Mead baseline (`nelder_mead_move`).

Parameter sets drawn from a fit's covariance come from `identification.uncertainty.sampling`.
"""

from .baselines import BaselineResult, grid_search, nelder_mead
from .bounds import bang_response, held_eccentricity, min_travel_time, top_speed, travel_bounds
from .cost import (AGGREGATES, CostScales, CostWeights, aggregate, batch_size, cost_terms, forward_mode,
                   make_objective, objective, simulate_step, total_cost, with_gains)
from .metrics import METRIC_UNITS, disturbance_metrics, first_crossing, step_metrics, trajectory_metrics
from .scenario import DT_STUDY, SEED_GAINS, StepScenario
from .search import OPTIMIZERS, IterationRecord, TuneResult, iter_tuning, tune_gains

__all__ = [
    "AGGREGATES", "DT_STUDY", "METRIC_UNITS", "OPTIMIZERS", "SEED_GAINS", "BaselineResult", "CostScales",
    "CostWeights", "IterationRecord", "StepScenario", "TuneResult", "aggregate", "bang_response",
    "batch_size", "cost_terms", "disturbance_metrics", "first_crossing", "forward_mode", "grid_search",
    "held_eccentricity", "iter_tuning", "make_objective", "min_travel_time", "nelder_mead", "objective",
    "simulate_step", "step_metrics", "top_speed", "total_cost", "trajectory_metrics", "travel_bounds",
    "tune_gains", "with_gains",
]
