"""The fit's checks of a trace before anything is compiled (issue 35):
`experiments.check_sampling` and `experiments.check_positions_move`."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from identification.data.csv_table import DataError
from identification.data.csv_files import load_trace
from identification.data.experiments import (MAX_SAMPLE_INTERVAL_S, STILL_MOVE_M, check_positions_move,
                                             check_sampling, make_experiment)
from ieha_jax import Params

from pathlib import Path

ODD = Path(__file__).resolve().parents[1] / "data" / "odd"


def test_a_trace_sampled_at_the_limit_passes_and_beyond_it_is_refused():
    trace = load_trace(ODD / "sparse_samples_at_rest.csv")
    with pytest.raises(DataError, match="sampled every 1 s"):
        check_sampling(trace)
    check_sampling(dataclasses.replace(trace, t=np.asarray(trace.t) * MAX_SAMPLE_INTERVAL_S))


def test_a_still_rod_is_refused_only_where_the_model_moves_it():
    """The rod at 0 while the valve swings: the model moves it by millimetres, so refused;
    the same file with the valve held shut (the model keeps the rod at rest), or with some
    scatter in y_mm, passes; and so does the 40-row step, which the model moves by less
    than `STILL_MOVE_M`."""
    trace = load_trace(ODD / "still_rod_valve_sine.csv")
    with pytest.raises(DataError, match="y_mm is 0 mm at all 1001 samples") as err:
        check_positions_move(make_experiment(trace), Params())
    assert err.value.column == "y_mm"
    shut = dataclasses.replace(trace, X=np.zeros_like(trace.X))
    check_positions_move(make_experiment(shut), Params())
    y = np.random.default_rng(0).normal(0.0, 1e-6, size=len(trace.t))
    check_positions_move(make_experiment(dataclasses.replace(trace, measured={"y_mm": y})), Params())
    step = make_experiment(load_trace(ODD / "short_step_row_dropped.csv"))
    assert np.ptp(np.asarray(step.predict(Params())["y_mm"])) < STILL_MOVE_M
    check_positions_move(step, Params())
