"""Identification of the IEHA's loss parameters from bench files, and PI gain tuning.

The public face of the package, re-exported from the modules that hold them.

Layout (imports run one way: ``cli -> report -> (fitting, tuning) -> ieha_jax``):

* fitting, at this level: `data` (load and validate CSV files), `experiments` (file to
  prediction), `objective`, `transforms`, `optimize`, `uncertainty`, `fitting` (the whole fit: `fit`), `params_io`,
  `sampling` (parameter sets from a fit's covariance), `synthetic`;
* `tuning/`: PI gains by gradient descent on the closed-loop simulation;
* `report/`: what a person reads (params.json, report.md, plots);
* `cli/`: the ``ieha`` command.
"""

from .data import DataError, SteadyCurve, Trace, load_dataset, load_datasets, load_trace
from .experiments import Experiment, make_experiment
from .fitting import FitError, FitResult, fit
from .optimize import Tolerances
from .params_io import ParamsFileError, read_fit_document, read_params
from .sampling import Covariance, read_covariance, sample_params
from .transforms import Transform
from .uncertainty import Uncertainty

__all__ = [
    "Covariance", "DataError", "Experiment", "FitError", "FitResult", "ParamsFileError", "SteadyCurve",
    "Tolerances", "Trace", "Transform", "Uncertainty", "fit", "load_dataset", "load_datasets", "load_trace",
    "make_experiment", "read_covariance", "read_fit_document", "read_params", "sample_params",
]
