"""Issue 35, item 5: a few sets of the phase-robustness suite (`identification.data.phase_sets`;
all of them: experiments/phase_suite.py, docs/real-bench-data.md). A plain fit (the shaft
angles fitted, the default) must recover every loss parameter within 3.5 standard errors
and each trace's angle within max(0.05 rad, 3.5 standard errors) around the circle,
and say converged."""

from __future__ import annotations

import math

import pytest

from identification.data import load_datasets
from identification.data.phase_sets import BY_NAME, Z_LIMIT
from identification.fit import fit


@pytest.mark.slow
@pytest.mark.parametrize("name", ["P1", "P10"])
def test_a_plain_fit_recovers_the_parameters_and_the_angles(tmp_path, name):
    """P1: the issue's clean set, both traces at 0, the step without e_mm. P10: a sine at
    4.4 rad whose first fit from the best of the eight angles at MODEL.md's defaults
    ended at its iteration cap (the scan at the fit's parameters now finds its angle)."""
    s = BY_NAME[name]
    res = fit(load_datasets(s.write(tmp_path / name)))
    assert res.converged, res.message
    z = s.z_scores(res.uncertainty)
    assert max(abs(v) for v in z.values()) <= Z_LIMIT, z
    angles = s.angle_errors(res)
    assert set(angles) == {"valve_step.csv", "sine_force.csv"}
    assert all(d <= tol for d, tol in angles.values()), angles
    assert math.isfinite(res.log_likelihood)
