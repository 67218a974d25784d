"""What a fit returns (`stages.fit`): the result, its starts, its sensor offsets, and
the error raised when no result may be written."""

from __future__ import annotations

import dataclasses

import numpy as np

from ieha_jax import Params

from .objective import FitProblem
from .optimize import IterationInfo
from .covariance import Uncertainty


class FitError(RuntimeError):
    """A fit that failed (NaN, divergence): no result may be written."""


@dataclasses.dataclass
class StartReport:
    index: int
    start: dict[str, float]
    cost: float
    converged: bool
    iterations: int
    status: str
    values: dict[str, float]


@dataclasses.dataclass(frozen=True)
class InitialStateEstimate:
    """A trace's fitted state at its first sample (``--initial-state fit``), SI.

    ``name`` is one of "initial_E", "initial_dE", "initial_phi" (set from the force balance,
    not fitted: its stderr is NaN), "initial_dY",
    "initial_P_v", "initial_z" (closed loop), "initial_theta" (the shaft angle)."""

    experiment: int
    name: str
    value: float
    stderr: float
    unit: str


@dataclasses.dataclass
class FitResult:
    problem: FitProblem
    u: np.ndarray
    params: Params
    uncertainty: Uncertainty
    sigma: dict[str, float]
    """Noise level per channel, SI."""
    sigma_given: tuple[str, ...]
    cost: float
    converged: bool
    status: str
    message: str
    iterations: int
    n_simulations: int
    n_jacobians: int
    history: list[IterationInfo]
    starts: list[StartReport]
    method: str
    notes: list[str]
    compile_s: float
    fit_s: float
    dt: float
    residuals_si: dict[str, np.ndarray]
    """prediction - measurement per channel (SI), in `FitProblem.blocks` order, offsets removed."""
    loss: str = "l2"
    loss_scale: float = float("inf")
    offsets: tuple["OffsetEstimate", ...] = ()
    sample_weights: np.ndarray | None = None
    """The robust loss's final weight of every residual (None for l2)."""
    initial_state: str = "rest"
    """"rest" (MODEL.md section 5) or "fit" (each trace's first state fitted)."""
    initial_states: tuple[InitialStateEstimate, ...] = ()
    sensor_lags: tuple = ()
    """`sensor_lag.LagEstimate` of every lagged channel (fitted or held), MODEL.md section 5."""
    log_likelihood: float = float("nan")
    """The log-likelihood at the optimum, each estimated channel's noise profiled out
    (`likelihood.log_likelihood`, up to a constant of the sample counts and the loss):
    what every choice between candidate fits compares."""
    jacobian: np.ndarray | None = None
    """The noise-weighted Jacobian of the model's residuals at the optimum, over the whole
    u (physical and nuisance coordinates), before sensor offsets and robust weights: what
    the score tests of the mechanism variants project on (`uncertainty.variant_tests`)."""
    variant_tests: tuple = ()
    """`fit.variant_scores.VariantTest` of each inactive variant, where they ran."""

    @property
    def warnings(self) -> list[str]:
        """What qualifies the result: noise levels at their floor, then the parameters
        the data do not determine. They are the uncertainty's warnings (the error bars
        rest on both), which params.json, report.md and the command line pass on."""
        return list(self.uncertainty.warnings)


@dataclasses.dataclass(frozen=True)
class OffsetEstimate:
    """A fitted sensor offset of one file's channel, in file units (measured = true + offset)."""

    experiment: int
    channel: str
    value: float
    stderr: float
