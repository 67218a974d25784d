"""ieha-jax: a differentiable simulator of the Integrated Electro-Hydraulic Actuator.

The public API is what this module re-exports; see MODEL.md for the equations.
"""

from .actuator import chamber_pressure_rate, chamber_volume, payload_acceleration
from .barrel import barrel_acceleration, barrel_rest_phi, stop_force
from .bench import BenchResult, bench_force, bench_initial_state, simulate_steady_bench
from .controller import integrator_rate, pi_command
from .dynamics import input_values_at, rest_state, state_rates, valve_command, vector_field
from .friction import friction_force
from .inputs import FunctionInputs, PiecewiseLinearInputs
from .integrate import METHODS, STATE_SCALES, ros2_step, sdirk_step
from .pump import delivered_flow, fill_efficiency, fill_efficiency_n, ideal_flow, leakage_flow
from .runtime import (SMALL_WHILE_LOOP_BYTES, use_compiled_loops, xla_flags_with_compiled_loops,
                      xla_flags_without_compiled_loops)
from .sensor import first_order_lag
from .simulate import DEFAULT_DT, Trajectory, simulate, simulate_sequence, substeps_for
from .smooth import sgn_s, softplus_k, ssqrt, step_k
from .types import (MECHANISMS, PARAM_NAMES, RPM, STATE_NAMES, UNKNOWN_PARAMS, VARIANT_PARAM_NAMES, VARIANT_PARAMS,
                    InputValues, Params, State, canonical_mechanisms, param_info)
from .valve import valve_chamber_rate, valve_flow, valve_opening, valve_time_constant

__version__ = "0.1.0"

__all__ = [name for name in dir() if not name.startswith("_")]
