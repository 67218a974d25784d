"""Identification of the IEHA's loss parameters from bench files, and PI gain tuning.

A house of capabilities, one subpackage each (imports run one way,
``cli -> report -> (design, tuning) -> uncertainty -> fit -> data -> ieha_jax``):

* `data/`: read and validate bench CSV files, experiments, parameter files, synthetic files;
* `fit/`: the fit itself (`fit.fit`): problem, optimisers, offsets, robust losses,
  initial states, covariance;
* `uncertainty/`: profile likelihoods, model comparison, sampling, residual diagnostics;
* `design/`: the bench test that pins the parameters down;
* `tuning/`: PI gains by gradient descent on the closed-loop simulation;
* `report/`: what a person reads (params.json, report.md, plots);
* `cli/`: the ``ieha`` command;
* `engine`: many independent fits at once (serial, local processes, Dask).

The public face is re-exported here; the whole fit is ``identification.fit.fit``.
"""

from . import fit
from .data import DataError, Experiment, ParamsFileError, SteadyCurve, Trace, load_dataset, load_datasets, \
    load_trace, make_experiment, read_fit_document, read_params
from .fit import FitError, FitResult, Tolerances, Transform, Uncertainty
from .uncertainty import Covariance, read_covariance, sample_params

__all__ = [
    "Covariance", "DataError", "Experiment", "FitError", "FitResult", "ParamsFileError", "SteadyCurve",
    "Tolerances", "Trace", "Transform", "Uncertainty", "fit", "load_dataset", "load_datasets", "load_trace",
    "make_experiment", "read_covariance", "read_fit_document", "read_params", "sample_params",
]
