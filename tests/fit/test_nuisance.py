"""`identification.fit.nuisance`'s horizon continuation of a trace's initial state
(`_enter_by_horizon`): which rows each stage weighs and what it holds, on a stand-in
problem (no simulation: the stages' bookkeeping, not the fit)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from identification.fit.nuisance import (HORIZON_GROWTH, START_SPAN_S, START_TOL, _enter_by_horizon,
                                         _horizon_rows)


@dataclasses.dataclass(frozen=True)
class _Experiment:
    x: np.ndarray


@dataclasses.dataclass(frozen=True)
class _Problem:
    """Two traces: experiment 0 of 200 ms at 5 kHz (channels a, b), experiment 1 of 10 rows."""

    experiments: tuple

    def blocks(self):
        return [(0, "a", slice(0, 1001)), (0, "b", slice(1001, 2002)), (1, "a", slice(2002, 2012))]


PROBLEM = _Problem((_Experiment(np.arange(1001) / 5e3 + 0.3), _Experiment(np.arange(10.0))))


def test_horizon_rows_leave_out_the_trace_s_later_samples_only():
    rows = _horizon_rows(PROBLEM, 0, 15e-3)
    assert rows.shape == (2012,)
    # 15 ms at 5 kHz from the first sample (t = 0.3 s): samples 0..75 of each channel
    np.testing.assert_array_equal(np.flatnonzero(rows[:1001]), np.arange(76))
    np.testing.assert_array_equal(np.flatnonzero(rows[1001:2002]), np.arange(76))
    assert rows[2002:].all()
    assert _horizon_rows(PROBLEM, 0, math.inf).all()
    assert _horizon_rows(PROBLEM, 0, 0.0)[:1001].sum() == 3  # at least 3 samples
    entered = np.r_[np.ones(2002), np.zeros(10)]  # experiment 1 not entered yet: stays out
    np.testing.assert_array_equal(_horizon_rows(PROBLEM, 0, 15e-3, entered), rows * entered)


@dataclasses.dataclass(frozen=True)
class _Out:
    """What `_enter_by_horizon` reads of an optimiser run."""

    u: np.ndarray
    cost: float


def test_enter_by_horizon_alternates_state_and_parameters_over_growing_horizons():
    calls = []

    def optimise(u, sigma, k, *, tol, hold, rows):
        calls.append((tol, hold, None if rows is None else int(rows[:1001].sum())))
        return _Out(u + 1.0, 1.0 if len(calls) != 2 else math.inf)  # the second run fails: ignored

    state_held, waiting = (0,), (2,)
    out = _enter_by_horizon(PROBLEM, optimise, np.zeros(3), {}, 0, 0, state_held, waiting, None, "final tol")
    horizons = [START_SPAN_S * HORIZON_GROWTH ** k for k in range(10)]
    expected = [int(h * 5e3 + 1e-9) + 1 for h in horizons if h < 0.2]
    assert [c[2] for c in calls] == [n for n in expected for _ in range(2)] + [None]
    assert [c[1] for c in calls] == [state_held, waiting] * len(expected) + [waiting]
    assert all(c[0] is START_TOL for c in calls[:-1]) and calls[-1][0] == "final tol"
    np.testing.assert_array_equal(out.u, np.full(3, len(calls) - 1.0))


def test_the_first_trace_to_enter_fits_its_state_alone_on_each_horizon():
    holds = []

    def optimise(u, sigma, k, *, tol, hold, rows):
        holds.append(hold)
        return _Out(u, 1.0)

    _enter_by_horizon(PROBLEM, optimise, np.zeros(3), {}, 0, 0, (0,), (), None, "tol", with_parameters=False)
    assert holds == [(0,)] * (len(holds) - 1) + [()]
