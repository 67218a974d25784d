"""Warnings of `identification.fit.covariance.analyse` for a parameter the data leave
undetermined: one run to 0 in its log coordinate, and one at an ordinary value."""

from __future__ import annotations

import math
import types

import numpy as np

from identification.fit.covariance import ZERO_FACTOR, analyse
from identification.fit.objective import SEARCH_BOUNDS
from identification.fit.transforms import Transform


def _problem(names):
    transforms = {n: Transform("log") for n in names}
    return types.SimpleNamespace(free=tuple(names), transforms=transforms,
                                 value_derivative=lambda u: np.exp(np.asarray(u, dtype=float)))


def _undetermined(value_of_second: float):
    """C_d determined, the second column all zero (the data do not see it)."""
    problem = _problem(("C_d", "F_C"))
    u = np.log([0.62, value_of_second])
    J = np.column_stack([np.linspace(1.0, 2.0, 50), np.zeros(50)])
    return analyse(problem, u, J)


def test_a_log_parameter_far_below_its_range_went_to_zero():
    tiny = SEARCH_BOUNDS["F_C"][0] / ZERO_FACTOR / 10
    unc = _undetermined(tiny)
    assert math.isinf(unc.stderr[1]) and math.isfinite(unc.stderr[0])
    (said,) = [w for w in unc.warnings if w.startswith("F_C:")]
    assert "went to 0" in said and "--compare" in said and "--fix F_C=0" in said


def test_an_undetermined_parameter_inside_its_range_is_not_determined():
    unc = _undetermined(5.0)
    (said,) = [w for w in unc.warnings if w.startswith("F_C:")]
    assert said == "F_C: not determined by the supplied data (infinite standard error)"
