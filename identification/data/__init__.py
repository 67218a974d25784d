"""Bench data: the files a test bench records, and what a fit makes of them.

* `csv_files`: read and validate the CSV files of MODEL.md section 5 (`load_dataset`,
  `load_datasets`; `DataError` names the file, row, column and what was expected), the
  table reading in `csv_table`;
* `gaps`: missing samples of a measured channel (a blank, NaN or NA cell; issue 38) and
  the channel's own sampling grid;
* `experiments`: a file as an experiment, its inputs and the model's prediction of it;
* `params_io`: parameter files (`params.json` of `ieha fit`, or ``{"name": value}``),
  and atomic writes (nothing is ever half-written);
* `synthetic`: synthetic bench files from stated true values (data/, the stress sets);
* `stress_sets`: issue 24's stress sets (truths, rates, late starts, phases, closed loop).
"""

from .csv_files import CHANNELS, DataError, SteadyCurve, Trace, load_dataset, load_datasets, load_trace
from .experiments import FIT_DT, Experiment, make_experiment, predict_all
from .params_io import ParamsFileError, read_fit_document, read_params

__all__ = [
    "CHANNELS", "DataError", "Experiment", "FIT_DT", "ParamsFileError", "SteadyCurve", "Trace", "load_dataset",
    "load_datasets", "load_trace", "make_experiment", "predict_all", "read_fit_document", "read_params",
]
