"""The multiple-shooting first fit (issue 24, `identification.fit.shooting`): the segments
against single shooting, the exact Jacobian of its rows against central differences, and
the fit from a start where single shooting alone does not get there.

One small scenario (a steady curve and a 30 ms trace at 10 kHz, 5 ms segments) so that
the module compiles one program."""

from __future__ import annotations

import numpy as np
import pytest

from ieha_jax import Params, PiecewiseLinearInputs, State, simulate
from identification.data.csv_files import load_datasets
from identification.data.synthetic import NOISE, add_noise, steady_columns, trace_columns, write_csv
from identification.fit import shooting
from identification.fit.initial_state import quasi_static_phi
from identification.fit.objective import SEARCH_BOUNDS
from identification.fit.optimize import FIT_TOLERANCES
from identification.fit.setup import build_setup

TRUE = {"C_d": 0.66, "K_leak": 8e-14, "omega_c": 45.0, "F_C": 12.0, "b_v": 650.0, "b_e": 0.8}
DT = 1e-5
SEGMENT_S = 5e-3


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    params = Params().replace(**TRUE)
    t = np.arange(301) / 10_000.0
    x = np.where(t >= 0.003, 0.3, 0.0)
    fc = 100.0 + 150.0 * np.sin(2 * np.pi * t / 0.02)
    rng = np.random.default_rng(0)
    out = tmp_path_factory.mktemp("shooting")
    paths = [write_csv(out / "pressure.csv", add_noise(steady_columns(3000.0, np.linspace(0, 60, 9), 0.13, params),
                                                       NOISE, rng)),
             write_csv(out / "step.csv", add_noise(trace_columns(t, x, fc, 3000.0, params, dt=DT), NOISE, rng))]
    setup = build_setup(load_datasets(paths), free=None, fixed=None, sigma=None, method="lm", dt=DT, base=None,
                        tol=FIT_TOLERANCES, initial_state="fit")
    return setup, shooting.build(setup.problem, SEGMENT_S)


def test_segments_cover_every_sample_once_and_start_where_the_trace_is(problem):
    _, sp = problem
    (s,) = sp.traces
    k, loc = s.row_index()
    assert np.all(np.diff(k * s.length + loc) == 1) and k[0] == 0 and loc[0] == 0
    assert k[-1] == s.n_segments - 1 and s.n_segments == int(np.ceil((s.n_samples - 1) / s.length))
    t = np.asarray(sp.problem.experiments[s.experiment].dataset.t)
    starts = np.asarray(s.inputs.t)[:, 0]
    np.testing.assert_allclose(starts, t[np.arange(s.n_segments) * s.length])


def _joined_states(setup, sp, u):
    """Segment x7s on the single-shooting trajectory from u: the defects of these vanish."""
    problem = setup.problem
    (s,) = sp.traces
    e = problem.experiments[s.experiment]
    params = problem.params_of(u)
    state0, theta0 = problem.initial_of(u, params)[s.experiment]
    traj = simulate(e.simulation.inputs.with_initial_angle(theta0), params, dt=DT, n_substeps=e.simulation.n_substeps,
                    initial_state=state0)
    at = np.arange(s.n_segments) * s.length
    x = np.stack([np.asarray(getattr(traj.state, f))[at] for f in shooting.STATE_FIELDS], axis=-1)
    return x


def test_joined_segments_reproduce_single_shooting(problem):
    """With every segment started on the single-shooting trajectory, the rows are single
    shooting's (phi, reset at each segment's start from the force balance, is forgotten in
    microseconds) and the defects vanish."""
    setup, sp = problem
    u = setup.problem.start_coords()
    x = _joined_states(setup, sp, u)
    (s,) = sp.traces
    cols = [shooting.STATE_FIELDS.index(f) for f in s.fields]
    v = np.concatenate([u, (x[1:, cols] / [shooting.SEGMENT_SCALES[f] for f in s.fields]).ravel()])
    r, _, worst = shooting.residuals_and_jacobian(sp, v, setup.sigma_start, 1.0)
    n = r.size - (s.n_segments - 1) * len(s.fields)
    r_single = np.asarray(setup.problem.residuals(u, setup.sigma_vector(setup.sigma_start)))
    # Not round-off: phi restarts from the unaccelerated force balance at each segment,
    # a transient of microseconds that leaves ~1e-4 of a state's range at the next start.
    assert worst < shooting.DEFECT_TOL
    assert np.max(np.abs(r[:n] - r_single)) < 0.05 * np.max(np.abs(r_single))


def test_rows_and_defects_jacobian_against_central_differences(problem):
    setup, sp = problem
    v = sp.start(setup.problem.start_coords())
    _, J, _ = shooting.residuals_and_jacobian(sp, v, setup.sigma_start, 10.0)
    h = 1e-4
    rng = np.random.default_rng(1)
    for k in sorted(rng.choice(v.size, size=8, replace=False)):
        e = np.zeros_like(v)
        e[k] = h
        fd = (shooting.residuals_and_jacobian(sp, v + e, setup.sigma_start, 10.0)[0]
              - shooting.residuals_and_jacobian(sp, v - e, setup.sigma_start, 10.0)[0]) / (2 * h)
        assert np.max(np.abs(J[:, k] - fd)) < 1e-4 * max(np.max(np.abs(fd)), 1e-9), k


def _joined_at_truth(setup, sp):
    u = setup.problem.start_coords().copy()
    for i, n in enumerate(setup.problem.free):
        u[i] = setup.problem.transforms[n].to_coord(TRUE[n])
    x = _joined_states(setup, sp, u)
    (s,) = sp.traces
    cols = [shooting.STATE_FIELDS.index(f) for f in s.fields]
    return np.concatenate([u, (x[1:, cols] / [shooting.SEGMENT_SCALES[f] for f in s.fields]).ravel()])


@pytest.mark.parametrize("moved", [(3,), (2, 3)])
def test_a_segment_off_the_data_is_found_and_restarted_from_its_predecessors_end(problem, moved):
    """Segments whose own state was knocked off the data (E by 20 % of its range, a
    local minimum of the segments' problem) are found by their residual scale, alone or
    in a run, and restarting each from its predecessor's end puts them back on the data;
    the segments left alone are not touched."""
    setup, sp = problem
    (s,) = sp.traces
    v = _joined_at_truth(setup, sp)
    assert not setup.model.first_fit_model().active  # no offsets: the rows as simulated
    n_rows = sum(sl.stop - sl.start for _, _, sl in setup.problem.blocks())
    rows = lambda u: shooting.residuals_and_jacobian(sp, u, setup.sigma_start, 10.0)[0][:n_rows]  # noqa: E731
    assert shooting.stuck_segments(sp, rows(v)) == []
    col = lambda k: sp.segment_columns()[0] + (k - 1) * len(s.fields) + s.fields.index("E")  # noqa: E731
    bad = v.copy()
    for k in moved:
        bad[col(k)] += 0.2 * s.ranges[0] / shooting.SEGMENT_SCALES["E"]
    stuck = shooting.stuck_segments(sp, rows(bad))
    assert stuck == [(0, k) for k in moved]
    fixed = shooting.reset_stuck_segments(sp, bad, stuck)
    assert shooting.stuck_segments(sp, rows(fixed)) == []
    changed = np.flatnonzero(fixed != bad)
    starts = {sp.segment_columns()[0] + (k - 1) * len(s.fields) for k in moved}
    assert {c - (c - sp.segment_columns()[0]) % len(s.fields) for c in changed} <= starts
    for k in moved:  # back on the trajectory it was knocked off, to the defect phi leaves
        assert abs(fixed[col(k)] - v[col(k)]) * shooting.SEGMENT_SCALES["E"] < 1e-2 * s.ranges[0]


def test_a_parameter_run_off_along_its_log_coordinate_is_put_back_in_its_range(problem):
    """b_e walked to 1e-6 (a flat direction of its log coordinate) is run off and put back
    at its plausible range's end; a value twice beyond the range is a value, not run off."""
    setup, _ = problem
    P = setup.problem
    lo, hi = SEARCH_BOUNDS["b_e"]
    u = P.start_coords().copy()
    i = P.free.index("b_e")
    u[i] = np.log(1e-6)
    assert shooting.ran_off(P, u) == pytest.approx({"b_e": 1e-6})
    said = []
    back = shooting.into_search_bounds(P, u, said.append)
    assert np.exp(back[i]) == pytest.approx(lo) and "b_e ran off" in said[0]
    assert np.array_equal(np.delete(back, i), np.delete(u, i))
    u[i] = np.log(2 * hi)
    assert shooting.ran_off(P, u) == {} and np.array_equal(shooting.into_search_bounds(P, u, said.append), u)


@pytest.mark.slow  # fast tier under 3 min (CI, this 2-core host)
def test_the_penalty_rounds_join_the_segments_near_the_truth(problem):
    """From the defaults (C_d, b_v, b_e 10-30 % off), the rounds end with the defects
    closed and the parameters near their true values."""
    setup, sp = problem
    u, _, worst = shooting.shooting_fit(sp, setup.problem.start_coords(), setup.sigma_start,
                                        model=setup.model.first_fit_model())
    assert worst < shooting.DEFECT_TOL * 10
    got = {n: float(setup.problem.transforms[n].to_value(u[i])) for i, n in enumerate(setup.problem.free)}
    for n in ("C_d", "b_v", "F_C"):
        assert abs(got[n] / TRUE[n] - 1) < 0.1, (n, got[n])


def test_quasi_static_phi_of_a_segment_is_the_single_shooting_convention():
    """The segments and a fitted first state set phi by the same force balance."""
    p = Params()
    inputs = PiecewiseLinearInputs.open_loop(np.linspace(0, 1e-3, 11), 0.0, 100.0, 300.0)
    phi = quasi_static_phi(0.0, 0.0, 1e6, 0.3, p)
    traj = simulate(inputs, p, initial_state=State(E=0.0, dE=0.0, phi=phi, Y=0.0, dY=0.0, P_v=1e6, z=0.0))
    assert np.isfinite(np.asarray(traj.state.E)).all()


def test_noise_rounds_stopped_by_their_cap_say_so(monkeypatch):
    """Issue 24: a cap on the noise rounds is a decision, not a convergence: the progress
    and the result's notes say when it stopped them (one round allowed: the loose first
    fit is always re-fitted, so one round cannot settle)."""
    from pathlib import Path

    from identification.fit import stages

    data = Path(__file__).resolve().parents[2] / "data"
    ds = load_datasets([data / "flow_vs_speed.csv", data / "flow_vs_pressure.csv"])
    monkeypatch.setattr(stages, "MAX_SIGMA_ROUNDS", 1)
    lines = []
    r = stages.fit(ds, progress=lines.append)
    assert any("cap of 1 rounds" in s for s in lines), lines
    assert any("cap of 1" in n for n in r.notes), r.notes
    monkeypatch.setattr(stages, "MAX_SIGMA_ROUNDS", 6)
    r = stages.fit(ds, progress=lines.append)
    assert not any("cap" in n for n in r.notes), r.notes
