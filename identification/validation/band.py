"""The 95 % prediction band of a simulation without measurements (``ieha simulate --band``,
issue 37): the fit's parameter covariance through the exact output Jacobian (the delta
method in the fitted coordinates), plus the channel's noise variance where the fit has a
noise level for it; the simulation starts at rest with the shaft at 0 (MODEL.md section 5),
so there is no nuisance quantity to refit. The Jacobian is the one `scoring` takes of
held-out files (`scoring.parameter_jacobian`): one evaluation of the fit's own program.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..data.csv_files import CHANNEL_UNITS
from ..data.experiments import make_experiment
from ..fit.covariance import Z95
from ..fit.objective import FitProblem
from .scoring import covariance_root, parameter_jacobian
from .source import FittedModel

BAND_CHANNELS = ("e_mm", "y_mm", "p_bar")
"""The outputs of a trace that a sensor measures (MODEL.md section 5)."""


def simulation_band(trace, model: FittedModel, *, compile_cache: dict | None = None) -> dict[str, np.ndarray]:
    """{channel: 1.96 standard deviations [file units]} at every sample of the trace's
    inputs; a `ValueError` naming the parameters where the covariance is not finite."""
    if model.undetermined:
        raise ValueError(f"the fit's covariance is not finite ({', '.join(model.undetermined)} undetermined): "
                         "no prediction band; fix those parameters and fit again")
    zeros = np.zeros(trace.n_samples)
    experiment = make_experiment(dataclasses.replace(trace, measured={c: zeros for c in BAND_CHANNELS}),
                                 dt=model.settings.dt)
    problem = FitProblem.build([experiment], (), model.params)
    sigma = {c: model.sigma.get(c, 1.0) for c in problem.channels}
    _, cols = parameter_jacobian(problem, model, np.zeros(0), sigma, compile_cache=compile_cache,
                                 say=lambda m: None, timings={})
    B = cols @ covariance_root(model.cov)
    par_var = np.sum(B * B, axis=1)
    out = {}
    for _, c, sl in problem.blocks():
        noise = 1.0 if c in model.sigma else 0.0
        out[c] = Z95 * sigma[c] * np.sqrt(noise + par_var[sl]) / CHANNEL_UNITS[c]
    return out
