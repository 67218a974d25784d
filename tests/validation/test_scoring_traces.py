"""Validation of traces against a fit (slow: fits and simulations): ``ieha fit --validate``
on held-out traces of the fitted actuator, the same fit against an actuator that has
mechanisms it lacks, and the calibration of the band over noise draws (issue 37)."""

import json
from pathlib import Path

import numpy as np
import pytest
from cli_support import run_cli

from ieha_jax import Params
from identification.data.csv_files import load_dataset
from identification.data.held_out import held_out_clean, held_out_set, write_held_out
from identification.data.synthetic import TRUE_VALUES, write_csv
from identification.data.variant_sets import variant_truth

DATA = Path(__file__).resolve().parents[2] / "data"
FILES = [DATA / n for n in ("flow_vs_pressure.csv", "flow_vs_speed.csv", "sine_force.csv", "valve_step.csv")]
TRUTH = Params().replace(**TRUE_VALUES)


@pytest.mark.slow
def test_fit_validate_consistent_on_the_fitted_actuator_inconsistent_on_another(tmp_path):
    from identification.cli.validate import read_model
    from identification.validation import validate

    held = write_held_out(tmp_path / "held", TRUTH, seed=11)
    code, out, err = run_cli(["fit", *FILES, "--out", tmp_path / "fit", *[a for p in held for a in ("--validate", p)]])
    assert code == 0, err
    doc = json.loads((tmp_path / "fit" / "validation.json").read_text())
    assert doc["verdict"] == "consistent", err
    for f in doc["files"]:
        assert set(f["channels"]) == {"y_mm", "p_bar", "e_mm"}
        for ch, c in f["channels"].items():
            assert c["verdict"] == "consistent" and 0.90 <= c["coverage_95"] <= 0.995, (f["file"], ch, c)
        assert f["channels"]["y_mm"]["fit_percent"] > 90
        assert "initial_theta" in f["nuisance"]  # each trace's own shaft angle
    report = (tmp_path / "fit" / "report.md").read_text()
    assert "Validation on held-out files" in report and "validation_two_tone.png" in report
    assert "overall: consistent" in err
    # The same fit, against traces of an actuator with breakaway friction and turbulent leakage.
    model, _ = read_model(str(tmp_path / "fit" / "params.json"))
    other = variant_truth(("stribeck", "turbulent_leak"))
    paths = write_held_out(tmp_path / "other", other, seed=12)
    v = validate([load_dataset(p) for p in paths], model)
    for f in v.files:
        assert any(c.verdict == "inconsistent" for c in f.channels), [(c.channel, c.reason) for c in f.channels]


@pytest.mark.slow
def test_band_coverage_near_95_percent_over_draws(tmp_path):
    """Held-out traces of the fit's own values (the fit's covariance and noise levels
    written by hand: the band's calibration, not a fit's): coverage near 0.95 on average
    and no file called inconsistent over 3 noise draws (6 files, 18 file-channels; the 50-draw study:
    experiments/validation_study.py)."""
    from identification.fit.objective import default_transform, sigma_from_file_units
    from identification.validation import FittedModel, Settings, validate

    names = tuple(TRUE_VALUES)
    cov = np.diag([3e-7, 1e-4, 2e-5, 5e-6, 1e-6, 1e-2])  # data/'s fit's error bars, in its coordinates
    model = FittedModel(params=TRUTH, names=names, transforms={n: default_transform(n) for n in names}, cov=cov,
                        sigma=sigma_from_file_units({"y_mm": 0.005, "p_bar": 0.05, "e_mm": 0.002}),
                        sigma_dof={"y_mm": 2500.0, "p_bar": 2500.0, "e_mm": 2500.0}, settings=Settings())
    cache: dict = {}
    coverage, verdicts = [], []
    for seed in range(3):
        clean = held_out_clean(TRUTH, seed)
        paths = [write_csv(tmp_path / f"{seed}_{name}", cols)
                 for name, cols in held_out_set(TRUTH, seed, clean=clean).items()]
        v = validate([load_dataset(p) for p in paths], model, compile_cache=cache)
        coverage += [c.coverage_95 for f in v.files for c in f.channels]
        verdicts += [f.verdict for f in v.files]
    assert verdicts == ["consistent"] * 6
    assert 0.935 <= float(np.mean(coverage)) <= 0.965, coverage
