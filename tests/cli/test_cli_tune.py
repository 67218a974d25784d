"""``ieha tune`` end to end (`identification.cli.tune`): outputs, bad input, failures.

The runs are short (a 2 mm step, 0.2 s at dt = 1e-4 s) so that the file runs in about a
minute on a 2-core machine.
"""

from __future__ import annotations

import json
import sys

import jax.numpy as jnp
import pytest

from identification import tuning as T
from identification.cli import main


def _write_fit_without_covariance(path):
    """A fit document with the parameters' values and no covariance."""
    vals = {"C_d": 0.6, "K_leak": 6e-14, "b_v": 700.0, "F_C": 4.0}
    path.write_text(json.dumps({"parameters": {n: {"value": v} for n, v in vals.items()}}))


@pytest.mark.slow
def test_cli_end_to_end(tmp_path, capsys):
    out = tmp_path / "tune"
    rc = main(["tune", "--out", str(out), "--yref-mm", "2", "--duration-s", "0.2", "--max-iter", "10",
               "--baseline", "grid", "--grid-n", "3"])
    assert rc == 0
    cap = capsys.readouterr()
    assert "iter   0" in cap.err and "iter   1" in cap.err  # progress on stderr
    assert "grid search" in cap.out and "gradient (lbfgs" in cap.out  # comparison on stdout
    doc = json.loads((out / "gains.json").read_text())
    assert doc["kp"] > 0 and doc["ki"] > 0
    assert doc["objective"]["after"] < doc["objective"]["before"]
    assert set(doc["metrics"]) == {"seed", "tuned"}
    for k in ("rise_time", "settling_time", "overshoot", "steady_state_error", "peak_jerk", "peak_X"):
        assert k in doc["metrics"]["tuned"]
    assert doc["bound"]["min_travel_time"] > 0
    assert doc["baselines"]["grid"]["simulations"] == 9
    assert {"seed_xmax_1mm", "seed_xmax_1.5mm"} <= set(doc["baselines"])
    assert doc["optimizer"]["simulations"] == doc["optimizer"]["history"][-1]["simulations"]
    for name in ("report.md", "step_response.png", "cost_history.png", "landscape.png"):
        assert (out / name).stat().st_size > 0
    assert (out / "step_response.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "## Baselines" in (out / "report.md").read_text()

    # An existing non-empty folder is refused unless --overwrite.
    rc = main(["tune", "--out", str(out), "--duration-s", "0.2"])
    assert rc == 2 and "--overwrite" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--xmax-mm", "-1"], "--xmax-mm must be positive"),
    (["--yref-mm", "0"], "--yref-mm must be a non-zero"),
    (["--duration-s", "0.2001"], "whole number"),
    (["--robust", "8"], "give --params"),
    (["--weights", "speed=1"], "unknown name 'speed'"),
])
def test_cli_bad_input_exits_2(tmp_path, capsys, argv, message):
    rc = main(["tune", "--out", str(tmp_path / "o"), *argv])
    assert rc == 2
    assert message in capsys.readouterr().err


def test_cli_bad_params_files_exit_2(tmp_path, capsys):
    f = tmp_path / "params.json"
    f.write_text("{not json")
    assert main(["tune", "--out", str(tmp_path / "o"), "--params", str(f)]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    _write_fit_without_covariance(f)
    assert main(["tune", "--out", str(tmp_path / "o"), "--params", str(f), "--robust", "8"]) == 2
    assert "covariance" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_nan_exits_1(tmp_path, capsys):
    # A negative density makes the orifice flow sqrt(2 / rho) NaN: a computation failure.
    f = tmp_path / "params.json"
    f.write_text(json.dumps({"rho": -840.0}))
    rc = main(["tune", "--out", str(tmp_path / "o"), "--params", str(f), "--duration-s", "0.05"])
    assert rc == 1
    assert "did not stay finite" in capsys.readouterr().err


def test_cli_falls_back_to_the_grid_without_scipy(monkeypatch):
    from identification.cli.tune import resolve_baseline

    pytest.importorskip("scipy")
    assert resolve_baseline("auto") == "nelder-mead"
    # sys.modules[name] = None makes `import name` raise ImportError.
    monkeypatch.setitem(sys.modules, "scipy", None)
    monkeypatch.setitem(sys.modules, "scipy.optimize", None)
    assert resolve_baseline("auto") == "grid"
    with pytest.raises(ImportError):
        T.nelder_mead(lambda x: jnp.sum(x**2))
