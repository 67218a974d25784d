"""After the fit: how far to trust it.

* `profile`: profile likelihoods of the fitted parameters (intervals beyond the
  quadratic approximation of the covariance; identifiability verdicts);
* `comparison`: which loss mechanisms the data support (nested models by likelihood
  ratio, AIC and BIC);
* `batch`: profiles and comparison as one batch of executor tasks;
* `sampling`: parameter sets drawn from a fit's covariance (robust tuning and design);
* `diagnostics`: the residual checks that say when the model does not fit a file
  (offsets, spikes, correlated residuals, late starts), each naming its remedy.

The covariance at the optimum itself is part of every fit (`fit.covariance`).
"""

from .batch import profile_and_compare
from .comparison import LOSS_MECHANISMS, Comparison, compare_mechanisms, mechanisms_of
from .diagnostics import Diagnostics, fit_diagnostics
from .profile import Profile, ProfileSettings, check_names, profile_fit
from .sampling import Covariance, read_covariance, sample_params

__all__ = [
    "Comparison", "Covariance", "Diagnostics", "LOSS_MECHANISMS", "Profile", "ProfileSettings", "check_names",
    "compare_mechanisms", "fit_diagnostics", "mechanisms_of", "profile_and_compare", "profile_fit",
    "read_covariance", "sample_params",
]
