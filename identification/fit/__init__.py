"""The fit: bench files in, the unknown parameters with error bars out.

The whole fit is `fit` (`stages`: its stages, in order). What it is built from:

* the problem: `objective` (weighted least squares over experiments, `FitProblem`),
  `transforms` (the fitted coordinates: log, logit), `setup` (the problem built and
  its residuals compiled), `buckets` and `program_store` (one compiled program for
  files of similar lengths, kept between sessions);
* the optimisers: `optimize` (Levenberg-Marquardt with exact Jacobians; optax Adam,
  L-BFGS);
* real bench files: `residual_model` (between the residuals and the optimiser),
  `offsets` (sensor offsets per file), `robust` (robust losses against spikes),
  `initial_state` and `nuisance` (recordings that start mid-test);
* the answer: `covariance` (error bars and identifiability at the optimum), `result`
  (`FitResult`);
* `tasks`: a fit as picklable executor tasks (multi-start; what profiles and model
  variants rebuild in a worker).
"""

from .covariance import Uncertainty
from .optimize import FIT_TOLERANCES, OptimResult, Tolerances
from .result import FitError, FitResult
from .stages import fit
from .transforms import Transform

__all__ = ["FIT_TOLERANCES", "FitError", "FitResult", "OptimResult", "Tolerances", "Transform", "Uncertainty", "fit"]
