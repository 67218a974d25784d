"""Validation: how far to trust a fitted model on files it has not seen (issue 37).

* `source`: what a validation takes from a fit (`FittedModel`: its parameters, covariance,
  noise levels and settings), from a params.json or a fit in memory;
* `scoring`: `validate`, each held-out file predicted at the fit's parameters, its own nuisance
  refitted, with a 95 % prediction band, the fit percentage, the band's coverage, the
  checks and a verdict per channel;
* `checks`: the checks behind the verdict and their levels;
* `band`: the prediction band of a simulation without measurements (``ieha simulate --band``).
"""

from .band import simulation_band
from .checks import ALPHA, Check
from .source import FittedModel, NotAFitError, Settings, from_document, from_result, held_lags, settings_of_result
from .scoring import ChannelValidation, FileValidation, Validation, validate

__all__ = ["ALPHA", "ChannelValidation", "Check", "FileValidation", "FittedModel", "NotAFitError", "Settings",
           "Validation", "from_document", "from_result", "held_lags", "settings_of_result", "simulation_band", "validate"]
