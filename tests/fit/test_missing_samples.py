"""Fits of files with missing samples (issue 38).

A channel logged at a lower rate, or one that dropped samples, has NaN there
(`identification.data.gaps`): the fit leaves those rows out, counts only the samples
present, and shares the compiled program of the same file without gaps.
"""

from __future__ import annotations

import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from ieha_jax import Params
from identification.data.csv_files import load_dataset, load_datasets
from identification.data.experiments import make_experiment
from identification.data.gaps import count_present
from identification.data.synthetic import (NOISE, add_noise, multirate_columns, steady_columns, trace_columns,
                                           write_csv)
from identification.fit.buckets import padding_of
from identification.fit.objective import FitProblem, initial_sigma, noise_guess, program_fingerprint
from identification.fit.stages import fit

TRUE = {"C_d": 0.66, "K_leak": 8e-14, "omega_c": 45.0, "F_C": 12.0, "b_v": 650.0, "b_e": 0.8}
DT = 1e-5
DATA = Path(__file__).resolve().parents[2] / "data"


@pytest.fixture(scope="module")
def columns():
    """The scenario of tests/fit/test_stages.py with noise: two steady curves and a 30 ms
    valve step at 10 kHz under a varying load."""
    params = Params().replace(**TRUE)
    t = np.arange(301) / 10_000.0
    rng = np.random.default_rng(7)
    cols = {"speed.csv": steady_columns(np.linspace(300, 5000, 10), 10.0, 0.25, params),
            "pressure.csv": steady_columns(3000.0, np.linspace(0, 60, 9), 0.13, params),
            "step.csv": trace_columns(t, np.where(t >= 0.003, 0.3, 0.0), 100.0 + 150.0 * np.sin(2 * np.pi * t / 0.02),
                                      3000.0, params, dt=DT)}
    return {k: add_noise(v, NOISE, rng) for k, v in cols.items()}


def _write(folder: Path, columns) -> list:
    return load_datasets([write_csv(folder / name, cols, overwrite=True) for name, cols in columns.items()])


def test_the_rows_are_the_samples_present_and_the_program_is_that_of_the_full_file(tmp_path, columns):
    gappy = dict(columns)
    step = multirate_columns(columns["step.csv"], {"p_bar": 5})
    step["e_mm"] = step["e_mm"].copy()
    step["e_mm"][[0, 1, 40, 41, 42, 300]] = np.nan  # the first sample too, and the last
    gappy["step.csv"] = step
    flow = columns["speed.csv"]["flow_lpm"].copy()
    flow[[2, 7]] = np.nan
    gappy["speed.csv"] = {**columns["speed.csv"], "flow_lpm": flow}
    full, holes = (FitProblem.build([make_experiment(d, dt=DT) for d in _load(tmp_path, name, cols)],
                                    ("K_leak", "omega_c")) for name, cols in (("full", columns), ("gappy", gappy)))
    counts = holes.channel_counts()
    assert counts == {"flow_lpm": 8 + 9, "y_mm": 301, "p_bar": 61, "e_mm": 295}
    assert sum(s.stop - s.start for _, _, s in holes.blocks()) == sum(counts.values())
    # One program for both: its shapes are those of the full files' grids.
    assert program_fingerprint(holes, "lm", DT) == program_fingerprint(full, "lm", DT)
    padding = padding_of(holes)
    assert padding.problem.full_grid and len(padding.rows) == sum(counts.values())
    # A steady curve's residuals (no simulation): the gappy problem's rows are the full
    # one's at the samples present, and the program's twin has zero rows at the gaps.
    speed_only = [FitProblem.build([p.experiments[0]], ("K_leak", "omega_c")) for p in (full, holes)]
    u, s = jnp.asarray(speed_only[0].start_coords()), jnp.ones(1)
    r_full, r_holes = (np.asarray(p.residuals(u, s)) for p in speed_only)
    np.testing.assert_array_equal(r_holes, np.delete(r_full, [2, 7]))
    r_twin = np.asarray(padding_of(speed_only[1]).problem.residuals(u, s))
    assert r_twin.size == 10 and np.all(r_twin[[2, 7]] == 0.0)
    np.testing.assert_array_equal(np.delete(r_twin, [2, 7]), r_holes)


def _load(tmp_path: Path, name: str, columns) -> list:
    folder = tmp_path / name
    folder.mkdir()
    return _write(folder, columns)


def test_the_first_noise_guess_of_a_channel_with_gaps():
    """The second differences of neighbouring samples present, at their distances on the
    channel's own grid: a 2 kHz channel on a 10 kHz grid, and one that dropped 20 % (to 10 %:
    a first guess, which the noise rounds replace)."""
    rng = np.random.default_rng(3)
    t = np.arange(20_000) / 10_000.0
    signal = 0.3 * np.sin(2 * np.pi * 5.0 * t)
    noisy = signal + rng.normal(0.0, 0.01, t.size)
    assert noise_guess(noisy) == pytest.approx(0.01, rel=0.1)
    slow = noisy.copy()
    slow[np.arange(t.size) % 5 != 0] = np.nan
    assert noise_guess(slow) == pytest.approx(0.01, rel=0.1)
    dropped = noisy.copy()
    dropped[rng.random(t.size) < 0.2] = np.nan
    assert noise_guess(dropped) == pytest.approx(0.01, rel=0.1)


def test_a_two_rate_file_fits(tmp_path, columns):
    """10 kHz y_mm beside 2 kHz p_bar on one time base, the p_bar cells between blank: the
    fit recovers the truth and counts p_bar's samples present."""
    two_rate = {**columns, "step.csv": multirate_columns({k: v for k, v in columns["step.csv"].items()
                                                          if k != "e_mm"}, {"p_bar": 5})}
    data = _load(tmp_path, "two_rate", two_rate)
    assert ",\n" in (tmp_path / "two_rate" / "step.csv").read_text()  # blank cells, as a logger writes them
    step = data[2]
    assert count_present(step.measured["p_bar"]) == 61 and count_present(step.measured["y_mm"]) == 301
    res = fit(data, dt=DT)
    assert res.converged, res.message
    assert res.problem.channel_counts()["p_bar"] == 61
    assert res.residuals_si["p_bar"].size == 61
    u = res.uncertainty
    for i, n in enumerate(u.names):
        assert abs(u.values[i] - TRUE[n]) < 3.0 * u.stderr[i], (n, u.values[i], u.stderr[i])
    assert res.sigma["p_bar"] * 1e-5 == pytest.approx(NOISE["p_bar"], rel=0.4)
    assert any("p_bar has 61 of 301 samples" in note for note in res.notes)


def _shift_bound(full, gappy) -> dict[str, tuple[float, float]]:
    """Per free parameter, (|shift| of the gappy fit's estimate from the full one's, the bound
    4 sqrt(SE_gappy^2 - SE_full^2) + 0.05 SE_full): the shift of a fit to a subset of the
    samples has the standard deviation sqrt(SE_gappy^2 - SE_full^2) (the information lost)."""
    out = {}
    for i, n in enumerate(full.uncertainty.names):
        se_f, se_g = full.uncertainty.stderr[i], gappy.uncertainty.stderr[i]
        bound = 4.0 * math.sqrt(max(se_g ** 2 - se_f ** 2, 0.0)) + 0.05 * se_f
        out[n] = (abs(gappy.uncertainty.values[i] - full.uncertainty.values[i]), bound)
    return out


def _with_gaps(path: Path, folder: Path, channel: str, missing) -> Path:
    """A copy of a data/ file with ``channel`` blank on the rows ``missing(n)`` (a mask)."""
    lines = path.read_text().splitlines()
    head = next(k for k, line in enumerate(lines) if line and not line.startswith("#"))
    j = lines[head].split(",").index(channel)
    rows = [line.split(",") for line in lines[head + 1:]]
    for row, gap in zip(rows, missing(len(rows))):
        if gap:
            row[j] = ""
    out = folder / path.name
    out.write_text("\n".join(lines[:head + 1] + [",".join(r) for r in rows]) + "\n")
    return out


@pytest.mark.slow
def test_removing_samples_moves_the_fit_no_more_than_the_information_lost(tmp_path):
    """The property of issue 38 on data/: e_mm of sine_force.csv on every 5th row only (a
    2 kHz barrel sensor), and p_bar of valve_step.csv with 30 % of its samples dropped at
    random, the first among them. Every estimate stays within 4 sqrt(SE_gappy^2 - SE_full^2)
    + 0.05 SE_full of the full files' fit. One compiled program (and one angle scan's) serves
    the three fits."""
    names = ["flow_vs_pressure.csv", "flow_vs_speed.csv", "sine_force.csv", "valve_step.csv"]
    cache: dict = {}
    full = fit(load_datasets([DATA / n for n in names]), compile_cache=cache)
    rng = np.random.default_rng(38)
    cases = {"e_mm every 5th row": ("sine_force.csv", "e_mm", lambda n: np.arange(n) % 5 != 0),
             "p_bar 30 % dropped": ("valve_step.csv", "p_bar", lambda n: (rng.random(n) < 0.3) | (np.arange(n) == 0))}
    for case, (name, channel, missing) in cases.items():
        folder = tmp_path / case.replace(" ", "_").replace("%", "pc")
        folder.mkdir()
        paths = [_with_gaps(DATA / n, folder, channel, missing) if n == name else DATA / n for n in names]
        gappy = fit(load_datasets(paths), compile_cache=cache)
        assert gappy.converged, (case, gappy.message)
        # the fit's program and the angle scan's (`setup._compile_scan_ahead`), both shared
        assert len(cache) == 2, f"a file with gaps compiled a program of its own: {sorted(cache)}"
        n_present = count_present(load_dataset(paths[names.index(name)]).measured[channel])
        assert gappy.problem.channel_counts()[channel] == full.problem.channel_counts()[channel] - (
            load_dataset(DATA / name).n_samples - n_present)
        for n, (shift, bound) in _shift_bound(full, gappy).items():
            assert shift <= bound, (case, n, shift, bound)


def test_initial_sigma_counts_the_samples_present(tmp_path, columns):
    """A channel without its first samples still starts near its noise level."""
    step = dict(columns["step.csv"])
    step["p_bar"] = step["p_bar"].copy()
    step["p_bar"][:50] = np.nan
    (trace,) = _load(tmp_path, "late", {"step.csv": step})
    problem = FitProblem.build([make_experiment(trace, dt=DT)], ("C_d",))
    assert initial_sigma(problem)["p_bar"] * 1e-5 == pytest.approx(NOISE["p_bar"], rel=0.3)
