"""`identification.data.synthetic`'s realistic bench variant (issue 13): the committed files of
data/realistic/ carry exactly the defects their README states, on top of data/'s noise;
seeded short variants put each defect where the record says; a late-started trace
re-simulated from its recorded state and shaft angle reproduces itself."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from ieha_jax import RPM, Params, PiecewiseLinearInputs, simulate
from identification.data.csv_files import load_datasets
from identification.data.synthetic import (CENTRING_TOL_M, NOISE, REALISTIC_OFFSETS, SCENARIOS, TRUE_VALUES, add_noise,
                                           realistic_datasets, realistic_readme, sample_times,
                                           sine_force_columns, valve_step_columns, write_csv)
from scenarios import relative_error

DATA = Path(__file__).resolve().parents[2] / "data"
TRACES = ("valve_step.csv", "sine_force.csv")
SHORT = {"valve_step.csv": 0.01, "sine_force.csv": 0.01}


def _spike_table(readme: str, name: str) -> dict[int, float]:
    """{sample: value added} from the README's spike table of one file."""
    section = readme.split(f"`{name}`, column `p_bar`")[1].split("\n\n", 2)[1]
    return {int(m[1]): float(m[2]) for m in re.finditer(r"^\| (\d+) \| [\d.]+ \| ([+-][\d.]+) \|$", section, re.M)}


def test_committed_files_carry_the_stated_defects():
    """data/realistic/ against data/ (no simulation): the steady curves are data/'s
    values; the traces have data/'s time and input columns; less the README's spikes,
    the pressure difference has no jump left (a jump is a sample's departure from its
    neighbours' mean; noise and the pressure's own dynamics give < 0.2 bar here, less
    than a third of the smallest spike, 1.5 bar); the on-time valve step differs
    by the stated offsets only (up to ~1e-7 in file units: data/ was made by an earlier
    integrator); the late-started sine trace starts at Y = 0 (its y_mm[0] is data/'s
    noise draw, to the centring's miss)."""
    real = {d.path.name: d for d in load_datasets(sorted((DATA / "realistic").glob("*.csv")))}
    clean = {d.path.name: d for d in load_datasets(sorted(DATA.glob("*.csv")))}
    assert set(real) == set(clean) == set(SCENARIOS)
    readme = (DATA / "realistic" / "README.md").read_text()
    for name in ("flow_vs_speed.csv", "flow_vs_pressure.csv"):
        np.testing.assert_array_equal(real[name].flow, clean[name].flow)
    for name in TRACES:
        r, c = real[name], clean[name]
        for field in ("t", "X", "F_c", "omega"):
            np.testing.assert_array_equal(getattr(r, field), getattr(c, field))
        dp = (r.measured["p_bar"] - c.measured["p_bar"]) / 1e5
        spikes = _spike_table(readme, name)
        assert len(spikes) == max(1, round(0.003 * r.n_samples))
        assert all(1.5 <= abs(added) <= 3.0 for added in spikes.values())
        # Less the stated spikes (rounded to 1e-4 bar in the README), nothing jumps.
        dp[list(spikes)] -= list(spikes.values())
        jump = dp[1:-1] - 0.5 * (dp[:-2] + dp[2:])
        assert np.max(np.abs(jump)) < 0.5, (name, int(np.argmax(np.abs(jump))) + 1)
    valve = REALISTIC_OFFSETS["valve_step.csv"]
    r, c = real["valve_step.csv"], clean["valve_step.csv"]
    spiked = np.zeros(r.n_samples, bool)
    spiked[list(_spike_table(readme, "valve_step.csv"))] = True
    dp = (r.measured["p_bar"] - c.measured["p_bar"]) / 1e5
    np.testing.assert_allclose(dp[~spiked], valve["p_bar"], atol=1e-7)
    np.testing.assert_allclose((r.measured["e_mm"] - c.measured["e_mm"]) * 1e3, valve["e_mm"], atol=1e-7)
    np.testing.assert_allclose(r.measured["y_mm"], c.measured["y_mm"], atol=1e-10)
    sine_r, sine_c = real["sine_force.csv"].measured["y_mm"], clean["sine_force.csv"].measured["y_mm"]
    assert abs(sine_r[0] - sine_c[0]) < 1e-7 and np.max(np.abs(sine_r - sine_c)) > 1e-4


@pytest.fixture(scope="module")
def short_variants():
    """Seed 7, 10 ms traces at dt = 1e-5 s: without defects, and noise-free with every
    defect (the sine trace 5 ms late)."""
    none = realistic_datasets(7, offsets={}, spikes={}, late_start_s={}, durations=SHORT, dt=1e-5)
    defects = realistic_datasets(7, noise={}, late_start_s={"sine_force.csv": 0.005}, durations=SHORT, dt=1e-5)
    return none, defects


@pytest.mark.slow
def test_without_defects_equals_the_clean_generation(short_variants):
    """No defects: exactly the columns `SCENARIOS` makes with the same seed and noise (the
    defects' own generator never shifts the noise draws)."""
    none, _ = short_variants
    params = Params().replace(**TRUE_VALUES)
    rng = np.random.default_rng(7)
    makers = dict(SCENARIOS, **{"valve_step.csv": lambda p: valve_step_columns(p, duration=0.01, dt=1e-5),
                                "sine_force.csv": lambda p: sine_force_columns(p, duration=0.01, dt=1e-5)})
    for name, make in makers.items():
        want = add_noise(make(params), NOISE, rng)
        assert list(none.columns[name]) == list(want)
        for column in want:
            np.testing.assert_array_equal(none.columns[name][column], want[column], err_msg=f"{name} {column}")
    assert none.spikes == {} and none.late_starts == {}


def test_defects_are_where_the_record_says(short_variants, tmp_path):
    """Noise-free: the valve step's pressure is the clean one plus its offset everywhere
    and its recorded spikes at their samples; the files written load with
    `load_datasets`; the README lists every spike and offset."""
    none_free = realistic_datasets(7, offsets={}, spikes={}, late_start_s={}, noise={}, durations=SHORT, dt=1e-5)
    _, defects = short_variants
    cols, base = defects.columns["valve_step.csv"], none_free.columns["valve_step.csv"]
    where, added = defects.spikes["valve_step.csv"]
    expected = base["p_bar"] + REALISTIC_OFFSETS["valve_step.csv"]["p_bar"]
    expected[where] += added
    np.testing.assert_allclose(cols["p_bar"], expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(cols["e_mm"], base["e_mm"] + REALISTIC_OFFSETS["valve_step.csv"]["e_mm"], atol=1e-15)
    np.testing.assert_array_equal(cols["y_mm"], base["y_mm"])
    paths = [write_csv(tmp_path / name, c) for name, c in defects.columns.items()]
    assert [d.kind for d in load_datasets(paths)] == ["steady", "steady", "transient", "transient"]
    readme = realistic_readme(defects)
    for name, (where, added) in defects.spikes.items():
        assert _spike_table(readme, name) == {int(i): round(float(v), 4) for i, v in zip(where, added)}
    assert "| `sine_force.csv` | `p_bar` | -0.1 |" in readme


def test_late_start_resimulates_from_its_record(short_variants):
    """The late sine trace keeps the on-time file's times; simulated from its recorded
    state and shaft angle (`simulate`'s initial_state, `with_initial_angle`) on the
    file's own inputs, it reproduces its noise-free columns (less the stated offsets and
    spikes) within the Newton tolerance's reach, 1e-8 of range (measured ~1e-11: the
    restart changes only the first step's predictor), and starts at Y = 0 but for the
    centring's miss (`CENTRING_TOL_M`)."""
    _, defects = short_variants
    late = defects.late_starts["sine_force.csv"]
    cols = {k: np.array(v) for k, v in defects.columns["sine_force.csv"].items()}
    np.testing.assert_array_equal(cols["time_s"], sample_times(0.01, 10_000.0))
    assert late.n_dropped == 50 and abs(float(late.state.Y)) <= CENTRING_TOL_M and cols["y_mm"][0] == 0.0
    where, added = defects.spikes["sine_force.csv"]
    cols["p_bar"][where] -= added
    for column, offset in REALISTIC_OFFSETS["sine_force.csv"].items():
        cols[column] = cols[column] - offset
    u = PiecewiseLinearInputs.open_loop(cols["time_s"], cols["x_mm"] * 1e-3, cols["fc_N"],
                                        cols["speed_rpm"] * RPM).with_initial_angle(late.theta0)
    traj = simulate(u, Params().replace(**TRUE_VALUES), dt=1e-5, initial_state=late.state)
    assert relative_error(np.asarray(traj.state.Y) - float(late.state.Y), cols["y_mm"] * 1e-3) < 1e-8
    assert relative_error(traj.state.P_v, cols["p_bar"] * 1e5) < 1e-8
    assert relative_error(traj.state.E, cols["e_mm"] * 1e-3) < 1e-8


def test_defects_for_unknown_files_are_refused():
    with pytest.raises(ValueError, match="trace files"):
        realistic_datasets(1, offsets={"flow_vs_speed.csv": {"flow_lpm": 0.1}})


@pytest.mark.slow
def test_phase_and_closed_loop_options_resimulate_from_their_record():
    """Stress-set options (issue 24): a closed-loop trace (`CLOSED_LOOP_SIGNALS`) recorded
    5 ms late with its shaft at 2 rad at the test's start. Noise-free, it is reproduced
    from its recorded state and shaft angle on the file's own (re-referenced) Y_ref, and
    the angle recorded at the first kept sample is 2 rad plus the turn made in 5 ms; the
    other files keep their noise draws (the added file comes last)."""
    name = "position_step.csv"
    data = realistic_datasets(7, noise={}, offsets={}, spikes={}, late_start_s={name: 0.005},
                              durations={**SHORT, name: 0.02}, dt=1e-5, phases={name: 2.0}, closed_loop=True)
    assert list(data.columns)[-1] == name
    late = data.late_starts[name]
    np.testing.assert_allclose(late.theta0, 2.0 + 3000.0 * RPM * 0.005, rtol=1e-12)
    cols = data.columns[name]
    assert "yref_mm" in cols and "x_mm" not in cols and cols["y_mm"][0] == 0.0
    u = PiecewiseLinearInputs.closed_loop(cols["time_s"], cols["yref_mm"] * 1e-3, cols["fc_N"],
                                          cols["speed_rpm"] * RPM).with_initial_angle(late.theta0)
    traj = simulate(u, Params().replace(**TRUE_VALUES), dt=1e-5, initial_state=late.state)
    assert relative_error(np.asarray(traj.state.Y) - float(late.state.Y), cols["y_mm"] * 1e-3) < 1e-8
    assert relative_error(traj.state.P_v, cols["p_bar"] * 1e5) < 1e-8
    on_time = realistic_datasets(7, durations=SHORT, dt=1e-5, late_start_s={})
    with_loop = realistic_datasets(7, durations={**SHORT, name: 0.02}, dt=1e-5, late_start_s={}, closed_loop=True)
    np.testing.assert_array_equal(on_time.columns["sine_force.csv"]["p_bar"],
                                  with_loop.columns["sine_force.csv"]["p_bar"])
    with pytest.raises(ValueError, match="trace files"):
        realistic_datasets(1, phases={name: 1.0})


@pytest.mark.slow  # 8-10 s: the fast tier stays under 3 min on the 2-core host
def test_a_late_start_is_centred_where_fixed_point_passes_fall_short():
    """30 ms late on data/'s truth, Y at the first kept sample moves with the rest position
    at a slope of ~1.12, so plain fixed-point passes shrink the miss only ~8x each (two left
    3.2 um, which biased K_leak by 4 standard errors on noise-free files); the secant passes
    reach `CENTRING_TOL_M`, and the recorded state is that of the kept first sample."""
    from identification.data.synthetic import late_start_columns, sine_force_signal

    cols, late = late_start_columns(sine_force_signal, 0.004, 0.03, Params().replace(**TRUE_VALUES), dt=1e-5)
    assert abs(late.y_shift_mm) * 1e-3 <= CENTRING_TOL_M and abs(float(late.state.Y)) <= CENTRING_TOL_M
    _, two = late_start_columns(sine_force_signal, 0.004, 0.03, Params().replace(**TRUE_VALUES), dt=1e-5,
                                centring_passes=1)
    assert abs(two.y_shift_mm) * 1e-3 > 100 * CENTRING_TOL_M  # what the secant passes are for
