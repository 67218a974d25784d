"""PI gain tuning on the closed-loop simulation (seed section 3.3, MODEL.md section 3).

The public names of the tuning capability; the code lives in the modules beside this
one.
"""

from .core import (AGGREGATES, METRIC_UNITS, OPTIMIZERS, SEED_GAINS, BaselineResult, CostScales, CostWeights,
                   IterationRecord, StepScenario, TuneResult, aggregate, bang_response, batch_size,
                   cost_terms, disturbance_metrics, first_crossing, forward_mode, grid_search, held_eccentricity,
                   iter_tuning, make_objective, min_travel_time, nelder_mead, objective,
                   simulate_step, step_metrics, top_speed, total_cost, trajectory_metrics,
                   travel_bounds, tune_gains, with_gains)
