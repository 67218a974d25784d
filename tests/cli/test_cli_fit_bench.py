"""``ieha fit`` on real bench data (issue 13): ``--offsets``, ``--loss``, ``--loss-scale`` and
``--initial-state`` (`identification.cli.fit`), and what params.json, report.md and the
printed tables say about them.

Bad values are refused before anything is compiled (the steady curves of data/). The end to
end run fits a 20 ms valve step (201 samples, as tests/cli/test_cli_fit.py) with a pressure
offset and two spikes, beside a steady curve with one flow spike: once plain (the diagnostics
must name both defects), once with ``--offsets p_bar --loss huber`` (they must stay quiet, and
the nuisance block and report sections must be written).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from identification.data import synthetic
from identification.cli import fit as cli_fit
from identification.cli import main
from ieha_jax import Params
from cli_support import run_cli

DATA = Path(__file__).resolve().parents[2] / "data"
STEADY = [str(DATA / "flow_vs_speed.csv"), str(DATA / "flow_vs_pressure.csv")]
P_OFFSET = 0.15
"""The pressure transducer's zero offset of the valve step [bar] (issue 13's example)."""
P_SPIKES = {60: 2.0, 140: -2.5}
"""Pressure spikes of the valve step: sample -> bar added (1.5-3 bar, as data/realistic)."""


@pytest.mark.parametrize("extra, message", [
    (["--offsets", "pbar"], "--offsets: unknown channel(s) pbar ('pbar': did you mean p_bar?)"),
    (["--offsets", "flow_lpm,flow_lpm"], "--offsets: channel(s) flow_lpm listed twice"),
    (["--offsets", "flow_lpm,"], "an empty channel"),
    (["--offsets", ""], "--offsets is empty"),
    (["--offsets", "p_bar"], "--offsets p_bar: no given file measures this channel; the files measure flow_lpm"),
    (["--loss", "l1"], "argument --loss: invalid choice: 'l1'"),
    (["--loss", "huber", "--loss-scale", "0"], "argument --loss-scale: expected a positive number, got '0'"),
    (["--loss", "huber", "--loss-scale", "-1"], "expected a positive number"),
    (["--loss", "cauchy", "--loss-scale", "nan"], "expected a positive number"),
    (["--loss", "huber", "--loss-scale", "big"], "expected a positive number"),
    (["--loss-scale", "2"], "--loss-scale 2 needs a robust loss: add --loss huber or --loss cauchy"),
    (["--initial-state", "zero"], "argument --initial-state: invalid choice: 'zero'"),
])
def test_bad_bench_options_exit_2(tmp_path, extra, message):
    out = tmp_path / "out"
    code, _, stderr = run_cli(["fit", *STEADY, "--out", str(out), *extra])
    assert code == 2
    lines = [line for line in stderr.splitlines() if "error:" in line]
    assert len(lines) == 1 and message in lines[0], stderr
    assert not out.exists()


def test_help_states_the_loss_scale_defaults():
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        main(["fit", "--help"])
    text = " ".join(out.getvalue().split())
    assert "Huber 1.345" in text and "Cauchy 2.385" in text
    for flag in ("--offsets", "--loss {l2,huber,cauchy}", "--initial-state {rest,fit}"):
        assert flag in text


def test_the_bench_options_reach_fit():
    args = argparse.Namespace(loss="huber", loss_scale=2.0, initial_state="fit")
    assert cli_fit._nuisance_options(None, args, ("p_bar",)) == {
        "offsets": ("p_bar",), "loss": "huber", "loss_scale": 2.0, "initial_state": "fit", "phase": "fit",
        "sensor_lags": (), "shooting_segment_s": None, "fallback_budget_s": None}  # issue 24: None is the fit's default (segments with fitted states)
    args.shooting_segment_ms = 5.0
    assert cli_fit._nuisance_options(None, args, ())["shooting_segment_s"] == pytest.approx(5e-3)


def test_command_line_records_the_new_options_only_when_given():
    parser = argparse.ArgumentParser()
    cli_fit.add_parser(parser.add_subparsers())
    plain = cli_fit.command_line(parser.parse_args(["fit", "a.csv", "--out", "o"]))
    assert not any(a.startswith(("--offsets", "--loss", "--initial")) for a in plain)
    bench = cli_fit.command_line(parser.parse_args(["fit", "a.csv", "--out", "o", "--offsets", "p_bar",
                                                    "--loss", "cauchy", "--loss-scale", "3"]))
    assert bench[-6:] == ["--offsets", "p_bar", "--loss", "cauchy", "--loss-scale", "3"]


@pytest.fixture(scope="module")
def bench_files(tmp_path_factory):
    """A short valve step with a pressure offset and two spikes, and a steady curve with one
    flow spike, both made with C_d and b_v off their defaults."""
    folder = tmp_path_factory.mktemp("bench")
    params = Params().replace(C_d=0.66, b_v=650.0)
    cols = synthetic.valve_step_columns(params, duration=0.02, dt=1e-5)
    cols = synthetic.add_noise(cols, synthetic.NOISE, np.random.default_rng(3))
    cols = synthetic.add_offsets(cols, {"p_bar": P_OFFSET})
    cols["p_bar"] = cols["p_bar"].copy()
    for sample, added in P_SPIKES.items():
        cols["p_bar"][sample] += added
    step = synthetic.write_csv(folder / "step.csv", cols)
    curve = synthetic.add_noise(synthetic.flow_vs_speed_columns(params), synthetic.NOISE, np.random.default_rng(4))
    curve["flow_lpm"] = curve["flow_lpm"].copy()
    curve["flow_lpm"][5] += 40 * synthetic.NOISE["flow_lpm"]
    speed = synthetic.write_csv(folder / "speed.csv", curve)
    return [str(step), str(speed)]


def _fit(files, out: Path, *extra):
    code, stdout, stderr = run_cli(["fit", *files, "--out", str(out), "--free", "C_d,b_v", "--dt", "1e-5", *extra])
    assert code == 0, stderr
    return json.loads((out / "params.json").read_text()), (out / "report.md").read_text(), stdout, stderr


@pytest.mark.slow
def test_plain_fit_names_the_offset_and_the_spikes(bench_files, tmp_path):
    doc, md, stdout, stderr = _fit(bench_files, tmp_path / "plain")
    warned = [w for w in doc["warnings"] if "--offsets" in w or "--loss huber" in w]
    assert any(w.startswith("step.csv, p_bar:") and "--offsets p_bar" in w for w in warned), doc["warnings"]
    assert any(w.startswith("step.csv, p_bar:") and "--loss huber" in w for w in warned), doc["warnings"]
    assert any(w.startswith("speed.csv, flow_lpm:") and "--loss huber" in w for w in warned), doc["warnings"]
    assert doc["warnings"][-len(doc["diagnostics"]["warnings"]):] == doc["diagnostics"]["warnings"]
    # The step's shaft phase is the only nuisance (fitted by default: no encoder).
    assert {k: list(v) for k, v in doc["nuisance"].items()} == {"step.csv": ["initial_theta"]}
    assert doc["loss"]["name"] == "l2" and doc["loss"]["scale"] is None
    assert all(n == 0 for d in doc["datasets"] for n in d["down_weighted"].values())
    assert "warning: step.csv, p_bar: the residuals have a mean of" in stderr
    assert "## Residual diagnostics" in md and "try --offsets p_bar" in md
    assert "offset_p_bar" not in md and "## Loss" not in md
    assert "offset_p_bar" not in stdout


@pytest.mark.slow
def test_offsets_and_huber_write_the_nuisance_block_and_report_sections(bench_files, tmp_path):
    out = tmp_path / "bench"
    doc, md, stdout, stderr = _fit(bench_files, out, "--offsets", "p_bar", "--loss", "huber")
    assert doc["command"][-4:] == ["--offsets", "p_bar", "--loss", "huber"]
    assert list(doc["nuisance"]) == ["step.csv"]
    offset = doc["nuisance"]["step.csv"]["offset_p_bar"]
    assert set(offset) == {"value", "stderr", "ci95", "unit"} and offset["unit"] == "bar"
    assert abs(offset["value"] - P_OFFSET) < 4 * offset["stderr"] and offset["stderr"] < 0.02
    lo, hi = offset["ci95"]
    assert lo < offset["value"] < hi and hi - lo == pytest.approx(2 * 1.96 * offset["stderr"], rel=1e-3)
    assert doc["loss"]["name"] == "huber" and doc["loss"]["scale"] == pytest.approx(1.345)
    step = next(d for d in doc["datasets"] if d["path"].endswith("step.csv"))
    assert step["down_weighted"]["p_bar"] >= len(P_SPIKES)
    curve = next(q for q in doc["fit_quality"] if q["file"].endswith("speed.csv"))
    assert curve["down_weighted"] >= 1
    # the remedies are in force: the diagnostics still measure, but say nothing
    entry = next(e for e in doc["diagnostics"]["entries"] if (e["file"], e["channel"]) == ("step.csv", "p_bar"))
    assert "outliers" in entry["remedied"] and entry["warned"] == []
    assert not any("--offsets p_bar" in w or "--loss huber" in w for w in doc["warnings"]), doc["warnings"]
    # spikes do not inflate the robust noise estimate
    assert doc["sigma"]["p_bar"] == pytest.approx(synthetic.NOISE["p_bar"], rel=0.3)
    for section in ("## Sensor offsets and initial states", "## Loss", "## Residual diagnostics",
                    "**Bench-data remedies**"):
        assert section in md, section
    assert "| `step.csv` | `offset_p_bar` |" in md
    assert "step.csv" in stdout and "offset_p_bar" in stdout and "loss huber (scale 1.345 sigma)" in stdout
    for name in ("fit_step.png", "residuals_step.png", "fit_speed.png", "residuals_speed.png"):
        assert (out / name).stat().st_size > 1000
