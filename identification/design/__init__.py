"""Optimal bench experiments: the test whose data pin the parameters down best (issue 16).

* `signals`: the smooth, band-limited, limit-respecting parametrisation of X(t) and F_c(t),
  and the reference excitations (step + sine, chirp, PRBS, multisine);
* `information`: the Fisher information of a test from the exact Jacobian of the
  simulated channels, the --with files' information, the D / A / E criteria, predicted
  standard errors;
* `optimize`: gradient descent (optax) on the criterion through the Jacobian;
* `eccentricity`: the bench's limit on |E| as a constraint (peak over 32 shaft angles,
  every candidate scaled in X to keep it);
* `verdict`: the test handed back (never worse than the best reference) and the gain in words;
* `study`: the whole design (references, descent, final prediction, robustness).

Numerics only: nothing here prints; progress goes through callbacks.
"""

from .information import (CRITERIA, INNER_DT, TRACE_CHANNELS, DesignProblem, Prediction, default_free,
                          design_criterion, make_information_function, predict, prediction_of,
                          trace_information, with_information)
from .optimize import DescentSettings, DesignResult, IterationRecord, design_signals, make_criterion_gradient
from .eccentricity import LIMIT_ANGLES, LIMIT_MARGIN, LimitCheck, check_limit, scale_to_limit
from .verdict import Candidate, choose, gain
from .study import DesignStudy, Robustness, ScoredReference, run_design, score_references
from .signals import (REFERENCE_FAMILIES, SAMPLE_RATE, DesignSignals, Reference, SignalLimits,
                      reference_signals, smoothing_kernel)

__all__ = [
    "LIMIT_ANGLES", "LIMIT_MARGIN", "Candidate", "LimitCheck", "check_limit", "choose", "gain", "scale_to_limit",
    "CRITERIA", "INNER_DT", "REFERENCE_FAMILIES", "SAMPLE_RATE", "TRACE_CHANNELS", "DescentSettings",
    "DesignProblem", "DesignResult", "DesignSignals", "IterationRecord", "Prediction", "Reference",
    "DesignStudy", "Robustness", "ScoredReference", "SignalLimits", "default_free", "design_criterion", "design_signals", "make_criterion_gradient",
    "make_information_function", "predict", "prediction_of", "reference_signals", "run_design", "score_references", "smoothing_kernel",
    "trace_information", "with_information",
]
