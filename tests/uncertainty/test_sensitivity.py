"""The chaotic-trace check (`identification.uncertainty.sensitivity`) on Jacobians built by
hand: rows of one size, rows growing exponentially, steady curves left out."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest

from identification.uncertainty.sensitivity import (GROWTH_LIMIT, MIN_TURNS, chaos_warnings, chaotic_traces,
                                                    sensitivity_growth, shaft_turns)


def _result(rows_of: dict[str, np.ndarray], converged: bool = True, steady: tuple[str, ...] = (),
            duration: float = 0.2, omega: float = 314.159):
    """A stand-in for a FitResult: one experiment per entry, one channel each, the given
    Jacobian rows (n samples x 2 free parameters) stacked in block order; each trace
    ``duration`` long at shaft speed ``omega`` [rad/s] (0.2 s at 3000 rpm: 10 turns)."""
    experiments, blocks, start = [], [], 0
    for k, (name, J) in enumerate(rows_of.items()):
        n = J.shape[0]
        t = np.linspace(0.0, duration, n)
        experiments.append(types.SimpleNamespace(name=name, dataset=None, x=t,
                                                 inputs=types.SimpleNamespace(t=t, omega=np.full(n, omega)),
                                                 kind="steady" if name in steady else "trace"))
        blocks.append((k, "p_bar", slice(start, start + n)))
        start += n
    problem = types.SimpleNamespace(n_free=2, experiments=experiments, blocks=lambda: blocks)
    J = np.vstack([np.hstack([J, np.ones((J.shape[0], 1))]) for J in rows_of.values()])  # a nuisance column
    return types.SimpleNamespace(problem=problem, jacobian=J, converged=converged)


def _rows(growth_per_trace: float, n: int = 400) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)
    a = np.exp(t * math.log(growth_per_trace))[:, None]
    return np.hstack([a, 0.5 * a]) * np.cos(40 * t)[:, None]


def test_rows_of_one_size_do_not_grow():
    g = sensitivity_growth(_result({"step.csv": _rows(1.0)}))
    assert g[0] == pytest.approx(1.0, rel=0.2)


def test_exponential_rows_grow_by_the_ratio_of_their_quarters():
    # the rows grow 1000x over the trace: about 1000^(1/2) between the second and the last quarter
    g = sensitivity_growth(_result({"sine.csv": _rows(1000.0)}))
    assert 20 < g[0] < 50


def test_steady_curves_and_results_without_a_jacobian_are_left_out():
    res = _result({"curve.csv": _rows(1000.0, n=30), "sine.csv": _rows(1.0)}, steady=("curve.csv",))
    assert set(sensitivity_growth(res)) == {1}
    res.jacobian = None
    assert sensitivity_growth(res) == {}


def test_a_chaotic_trace_is_named_only_where_the_fit_misfits_it():
    chaotic = {"sine.csv": _rows(1000.0), "step.csv": _rows(1.0)}
    assert sensitivity_growth(_result(chaotic))[0] > GROWTH_LIMIT
    assert chaos_warnings(_result(chaotic), set()) == []  # followed: no remedy needed
    for res, misfit in ((_result(chaotic), {"sine.csv"}), (_result(chaotic, converged=False), set())):
        out = chaos_warnings(res, misfit)
        assert len(out) == 1 and out[0].startswith("sine.csv: ") and "chaotic" in out[0]
        assert "first 67 ms" in out[0]
    assert chaos_warnings(_result(chaotic), {"step.csv"}) == []  # the misfit is elsewhere


def test_growth_that_is_not_sustained_or_too_short_is_not_chaos():
    t = np.linspace(0.0, 1.0, 400)[:, None]
    late_jump = np.hstack([t, t]) ** 0 * np.where(t > 0.75, 30.0, 1.0)  # one late jump, 1x then 30x
    assert sensitivity_growth(_result({"sine.csv": late_jump}))[0] > GROWTH_LIMIT
    assert chaotic_traces(_result({"sine.csv": late_jump})) == {}
    short = _result({"step.csv": _rows(1000.0, n=40)}, duration=0.004)  # 0.2 turns
    turns = shaft_turns(short.problem.experiments[0])
    assert turns == pytest.approx(0.2, rel=1e-3) and turns < MIN_TURNS
    short.converged = False
    assert chaotic_traces(short) == {} and chaos_warnings(short, set()) == []
    assert set(chaotic_traces(_result({"sine.csv": _rows(1000.0)}))) == {0}
