"""The tuning scenario (`identification.tuning.scenario`): validation, force ramp, time step.

The scenarios are short (a 2 mm step, 0.2 s at dt = 1e-4 s, 2,000 implicit steps) so
that the file runs in under a minute on a 2-core machine; the longer checks are
marked slow.
"""

from __future__ import annotations

import jax.numpy as jnp
import pytest

from ieha_jax import Params
from identification import tuning as T

SHORT = T.StepScenario(y_step=2e-3, duration=0.2)
"""2 mm in 0.2 s: the top-speed travel takes 33 ms, so the step completes."""


def test_scenario_validation():
    with pytest.raises(ValueError, match="whole number"):
        T.StepScenario(duration=0.01005, sample_dt=1e-3, dt=1e-4)
    with pytest.raises(ValueError, match="non-zero"):
        T.StepScenario(y_step=0.0)
    sc = T.StepScenario(duration=0.2, force=100.0, force_time=0.1, force_ramp=0.01)
    F = sc.force_samples()  # every 2e-4 s
    assert F[500] == 0.0 and F[550] == pytest.approx(100.0) and F[525] == pytest.approx(50.0)


# --------------------------------------------------------------------------------------
# Slow: the time step
# --------------------------------------------------------------------------------------

@pytest.mark.slow
def test_coarse_time_step_changes_the_objective_little():
    p = Params()
    x = jnp.log(jnp.asarray(T.SEED_GAINS))
    J = {}
    for dt in (1e-5, 1e-4):
        sc = SHORT.replace(dt=dt)
        J[dt] = float(T.make_objective(p, sc, T.CostWeights(), scales=T.CostScales.for_scenario(p, SHORT))(x))
    # Seed's gains (no end-stop impact): 1e-4 relative (2 s scenario: 7e-5, DT_STUDY).
    assert J[1e-4] == pytest.approx(J[1e-5], rel=1e-3)
