"""What a person reads: the files of a fit (params.json, report.md, plots), of a tuning
run and of a simulation. Imports the fitting and tuning code, never the CLI."""

from .common import PLOT_DPI, Plot
from .fit import (CHANNEL_NAMES, FORMAT, METHOD_NAMES, DatasetFit, WrittenFiles, dataset_fits, make_plots,
                  markdown_report, parameter_table, params_document, steady_axis, write_outputs, write_params,
                  write_report)
