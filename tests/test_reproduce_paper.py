"""experiments/reproduce_paper.py runs (fast mode) and its summary's numbers come from the run.

Two fast runs (~20-30 s each on a 2-core machine): the default model and one with the
micro-valve's discharge coefficient changed through the script's hidden ``--set`` option.
The summary must quote the valve time constant that `valve_time_constant` gives for the
parameters of each run, so a number typed into the text would fail the second run.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from identification.tuning import first_crossing

from ieha_jax import Params, valve_time_constant

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ("fig4_open_loop_steps.png", "fig5_sine_force.png", "fig7_closed_loop_xmax1.png",
           "fig8_closed_loop_xmax1p5.png", "fig9_flow_vs_speed.png", "fig10_flow_vs_pressure.png")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _script():
    if "reproduce_paper" in sys.modules:
        return sys.modules["reproduce_paper"]
    spec = importlib.util.spec_from_file_location("reproduce_paper", ROOT / "experiments" / "reproduce_paper.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def rp():
    return _script()


@pytest.fixture(scope="module")
def runs(rp, tmp_path_factory):
    """Fast runs with the default C_d and with C_d = 0.5 (no fit file: the steady fit runs)."""
    out = {}
    no_fit = tmp_path_factory.mktemp("nofit") / "params.json"  # does not exist
    for name, extra in (("default", []), ("cd05", ["--set", "C_d=0.5"])):
        folder = tmp_path_factory.mktemp(name) / "paper"
        rc = rp.main(["--fast", "--out", str(folder), "--fit", str(no_fit), *extra])
        assert rc == 0
        out[name] = folder
    return out


@pytest.mark.slow
def test_outputs_exist(runs):
    for folder in runs.values():
        for name in FIGURES:
            data = (folder / name).read_bytes()
            assert data[:8] == PNG_MAGIC and len(data) > 20_000, name  # a real figure, not a stub
        text = (folder / "summary.md").read_text()
        assert "| quantity | seed | ours (this run) | why they differ |" in text
        assert "fast mode" in text
        json.loads((folder / "summary.json").read_text())


@pytest.mark.slow
@pytest.mark.parametrize("name, C_d", [("default", 0.62), ("cd05", 0.5)])
def test_valve_time_constant_is_the_runs(rp, runs, name, C_d):
    text = (runs[name] / "summary.md").read_text()
    tau = float(valve_time_constant(Params().replace(C_d=C_d)))
    assert f"{rp._ms(tau)} (`valve_time_constant`, linearised)" in text
    doc = json.loads((runs[name] / "summary.json").read_text())
    assert doc["fig4"]["tau_valve_linear_s"] == pytest.approx(tau, rel=1e-12)


@pytest.mark.slow
def test_summary_follows_the_parameters(runs):
    """Changing C_d changes the valve numbers (linear and simulated) in the summary, and the
    numbers of the JSON appear formatted in the markdown."""
    docs = {k: json.loads((v / "summary.json").read_text()) for k, v in runs.items()}
    texts = {k: (v / "summary.md").read_text() for k, v in runs.items()}
    assert texts["default"] != texts["cd05"]
    a, b = docs["default"]["fig4"], docs["cd05"]["fig4"]
    # tau ~ 1 / C_d exactly; the simulated rise grows too (a slower valve).
    assert b["tau_valve_linear_s"] / a["tau_valve_linear_s"] == pytest.approx(0.62 / 0.5, rel=1e-12)
    assert b["t63_sim_s"] > a["t63_sim_s"]
    rp = _script()
    for k in runs:
        d = docs[k]
        assert f"{rp._ms(d['fig4']['t63_sim_s'])} (63 % of the 0 -> 0.5 mm step, simulated)" in texts[k]
        m = d["closed"]["1_SI"]
        assert f"SI gains: 90 % at {rp._ms(m['t90'])}" in texts[k]
        assert f"{rp._f(d['steady']['q_ideal_lpm'], 4)} L/min" in texts[k]


def test_refuses_non_empty_out(rp, tmp_path, capsys):
    (tmp_path / "keep.txt").write_text("x")
    assert rp.main(["--fast", "--out", str(tmp_path)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert (tmp_path / "keep.txt").read_text() == "x"


def test_metric_helpers(rp):
    import numpy as np

    t = np.linspace(0.0, 1.0, 1001)
    assert first_crossing(t, t, 0.25) == pytest.approx(0.25)
    assert first_crossing(t, t, 2.0) == float("inf")
    # A sine about 3 over non-whole periods: the whole-period mean is 3 to rounding.
    y = 3.0 + np.sin(2 * np.pi * 7.3 * t)
    assert rp.whole_period_mean(t, y) == pytest.approx(3.0, abs=2e-3)
    x = rp.staircase(t, ((0.1, 1.0), (0.5, -1.0)), 0.01)
    assert x[0] == 0.0 and x[300] == 1.0 and x[-1] == -1.0
    p = Params()
    assert rp.barrel_hold_limit(p) == pytest.approx(p.S_v * p.S_e * p.P0 / p.S_p)
