"""Issue 24's stress sets (`identification.data.stress_sets`), fitted as a user remedies
real bench files (offsets, Huber loss, fitted initial states: the multiple-shooting first
fit): every loss parameter within `Z_LIMIT` standard errors of the truth. One of the sets
runs here (each is a generation at 2.5e-6 s and a fit of its own shapes, ~1.5 min on the
2-core machine); `experiments/stress_suite.py` runs them all (docs/multiple-shooting.md)."""

from __future__ import annotations

import numpy as np
import pytest

from identification.data.csv_files import load_datasets
from identification.data.stress_sets import BY_NAME, SETS, TRUTHS, Z_LIMIT
from identification.fit import fit

FREE = ("C_d", "K_leak", "omega_c", "F_C", "b_v", "b_e")
"""MODEL.md's six unknown loss parameters: every set's truth names them all."""

def test_the_suite_spans_what_the_issue_asks_for():
    """At least 10 sets: 2-20 kHz, 5-60 ms late, unknown phases, a set with two late
    traces, a closed loop, other truths than data/'s."""
    assert len(SETS) >= 10
    rates = {r for s in SETS for r in s.rates.values()}
    late = {v for s in SETS for v in s.late.values()}
    assert min(rates) <= 2e3 and max(rates) >= 2e4
    assert min(late) <= 0.005 and max(late) >= 0.06
    assert any(s.phases for s in SETS) and any(s.closed_loop for s in SETS)
    assert any(len(s.late) >= 2 for s in SETS)
    assert len({s.truth for s in SETS}) >= 3 and set(TRUTHS) >= {s.truth for s in SETS}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["S7"])
def test_a_stress_set_recovers_every_parameter_within_the_limit(name, tmp_path):
    """S7: both traces late and phased, truth T2. (S9, a closed loop at 5 kHz late and
    phased beside a late sine, took 151 s of a slow tier that ran 20 min 41 s in all on the
    2-core host; it runs in `experiments/stress_suite.py` with the others.)"""
    s = BY_NAME[name]
    files = s.write(tmp_path / name)
    res = fit(load_datasets(files), offsets=("p_bar", "e_mm"), loss="huber", initial_state="fit")
    z = s.z_scores(res.uncertainty)
    assert set(z) == set(TRUTHS[s.truth]) == set(FREE)
    assert res.converged, res.message
    assert max(abs(v) for v in z.values()) <= Z_LIMIT, z
    assert all(np.isfinite(list(z.values())))
