"""The 95 % prediction band of a simulation without measurements (``ieha simulate --band``,
issue 37): the fit's parameter covariance through the exact output Jacobian (the delta
method in the fitted coordinates), plus the channel's noise variance where the fit has a
noise level for it; the simulation starts at rest with the shaft at 0 (MODEL.md section 5),
so there is no nuisance quantity to refit.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..data.csv_files import CHANNEL_UNITS
from ..data.experiments import make_experiment
from ..fit.objective import FitProblem
from ..uncertainty.directional import directional_columns
from .source import FittedModel

Z95 = 1.959963984540054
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
    problem = FitProblem.build([experiment], model.names, model.params, transforms=dict(model.transforms))
    sigma = {c: model.sigma.get(c, 1.0) for c in problem.channels}
    k = len(model.names)
    _, cols = directional_columns(problem, [model.u_hat] * k, np.eye(k), sigma, dt=model.settings.dt,
                                  compile_cache=compile_cache, kind="simulation_band")
    w, V = np.linalg.eigh(0.5 * (model.cov + model.cov.T))
    B = cols @ (V * np.sqrt(np.clip(w, 0.0, None)))
    par_var = np.sum(B * B, axis=1)
    out = {}
    for _, c, sl in problem.blocks():
        noise = 1.0 if c in model.sigma else 0.0
        out[c] = Z95 * sigma[c] * np.sqrt(noise + par_var[sl]) / CHANNEL_UNITS[c]
    return out
