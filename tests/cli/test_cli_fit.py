"""``ieha fit`` end to end (issue 3, item 5; `identification.cli.fit`).

The steady flow curves of data/ fit in about 2 s (no simulation to compile), so most
checks run on them; one slow test fits a short synthetic valve step (20 ms at 10 kHz).
Bad inputs are refused before anything is compiled.
"""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from identification.data import synthetic
from identification.data.synthetic import TRUE_VALUES
from ieha_jax import Params
from cli_support import run_cli

DATA = Path(__file__).resolve().parents[2] / "data"
STEADY = [str(DATA / "flow_vs_speed.csv"), str(DATA / "flow_vs_pressure.csv")]


def strict_json(path: Path):
    def reject(name):
        raise AssertionError(f"non-finite number {name} in {path}")
    return json.loads(path.read_text(), parse_constant=reject)


def check_document(doc: dict, free: set[str], mechanisms: tuple[str, ...] = ()) -> None:
    """The params.json structure of issue 3, item 5 (and the variants of issue 36)."""
    assert doc["mechanisms"] == list(mechanisms)
    assert list(doc["parameters"]) == list(Params(mechanisms=mechanisms).active_names)
    for name, e in doc["parameters"].items():
        assert e["free"] == (name in free), name
        assert isinstance(e["unit"], str) and isinstance(e["value"], float)
        if e["free"]:
            lo, hi = e["ci95"]
            assert lo < e["value"] < hi and e["stderr"] > 0, name
        else:
            assert e["stderr"] is None and e["ci95"] is None
    assert set(doc["correlation"]["names"]) == free
    n = len(free)
    assert np.array(doc["correlation"]["matrix"]).shape == (n, n)
    assert np.array(doc["covariance"]["matrix"]).shape == (n, n)
    assert set(doc["covariance"]["transforms"]) == free
    for key in ("cost", "converged", "iterations", "datasets", "method", "sigma", "singular_values",
                "warnings", "notes", "starts", "timings", "dt"):
        assert key in doc, key


@pytest.fixture(scope="module")
def steady_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fit") / "steady"
    code, stdout, stderr = run_cli(["fit", *STEADY, "--out", str(out)])
    return code, out, stdout, stderr


def test_steady_end_to_end(steady_run):
    code, out, stdout, stderr = steady_run
    assert code == 0, stderr
    doc = strict_json(out / "params.json")
    check_document(doc, {"K_leak", "omega_c"})
    assert doc["converged"] is True and doc["method"] == "lm"
    assert set(doc["sigma"]) == {"flow_lpm"} and doc["sigma_source"]["flow_lpm"] == "estimated"
    # data/ is made with 0.003 L/min of noise; 27 points estimate it to about +-15 % (1 sigma)
    assert 0.0015 < doc["sigma"]["flow_lpm"] < 0.0045
    assert [d["path"] for d in doc["datasets"]] == STEADY
    assert [(d["kind"], d["rows"], d["channels"]) for d in doc["datasets"]] == [
        ("steady", 14, ["flow_lpm"]), ("steady", 13, ["flow_lpm"])]
    for name in ("K_leak", "omega_c"):  # the synthetic truth, within 3 standard errors
        e = doc["parameters"][name]
        assert abs(e["value"] - TRUE_VALUES[name]) < 3 * e["stderr"], name
    # report and plots
    md = (out / "report.md").read_text()
    pngs = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", md)
    assert set(pngs) == {"fit_flow_vs_speed.png", "fit_flow_vs_pressure.png", "residuals_flow_vs_speed.png",
                         "residuals_flow_vs_pressure.png", "cost_history.png"}
    for name in pngs:
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    # progress on stderr, the table on stdout
    assert "compiling" in stderr and re.search(r"iter +1: cost", stderr) and "noise estimate round" in stderr
    assert "not fitted: C_d, F_C, b_v, b_e" in stderr
    assert re.search(r"noise estimate round 1: flow_lpm=0\.00\d+ L/min", stderr)  # file units, not SI
    assert re.search(r"^K_leak +\d", stdout, re.M) and re.search(r"^omega_c +\d", stdout, re.M)
    assert "converged" in stdout


def test_refuses_non_empty_out(steady_run):
    code0, out, _, _ = steady_run
    assert code0 == 0
    before = (out / "params.json").read_bytes()
    code, _, stderr = run_cli(["fit", *STEADY, "--out", str(out)])
    assert code == 2 and "not empty" in stderr and "--overwrite" in stderr
    assert (out / "params.json").read_bytes() == before


def test_fix_sigma_starts_overwrite(steady_run, tmp_path):
    _, first, _, _ = steady_run
    out = tmp_path / "again"
    shutil.copytree(first, out)
    code, stdout, stderr = run_cli(["fit", *STEADY, "--out", str(out), "--overwrite", "--free", "K_leak",
                                    "--fix", "omega_c=45", "--sigma", "flow_lpm=0.003", "--starts", "3",
                                    "--seed", "1"])
    assert code == 0, stderr
    doc = strict_json(out / "params.json")
    check_document(doc, {"K_leak"})
    assert doc["parameters"]["omega_c"]["value"] == 45.0
    assert doc["parameters"]["omega_c"]["source"] == "fixed (--fix)"
    assert doc["sigma"] == {"flow_lpm": pytest.approx(0.003, rel=1e-12)}  # given in L/min, kept
    assert doc["sigma_source"] == {"flow_lpm": "given"}
    assert len(doc["starts"]) == 3 and sum(s["best"] for s in doc["starts"]) == 1
    assert "start 3/3" in stderr and "noise estimate" not in stderr  # nothing to estimate


@pytest.mark.parametrize("extra, message", [
    (["--free", "C_d,Kleak"], "unknown parameter(s) Kleak"),
    (["--fix", "rho=abc"], "expected a number"),
    (["--fix", "rho"], "expected name=value"),
    (["--fix", "bogus=1"], "unknown parameter(s) bogus"),
    (["--fix", "rho=nan"], "finite"),
    (["--sigma", "y_mm=0.005"], "no given file measures"),
    (["--sigma", "flow=0.003"], "unknown channel(s) flow"),
    (["--sigma", "flow_lpm=-1"], "must be positive"),
    (["--free", "K_leak", "--fix", "K_leak=1e-13"], "both in --free and --fix"),
    (["--fix", "K_leak=1e-13", "--fix", "omega_c=40"], "nothing to fit"),
    (["--sensor-lag", "p_bar=-1ms"], "must be a positive number"),
    (["--sensor-lag", "flow_lpm"], "unknown channel 'flow_lpm'"),
    (["--sensor-lag", "p_bar"], "no transient or closed-loop trace measures p_bar"),
])
def test_bad_options_exit_2(tmp_path, extra, message):
    out = tmp_path / "out"
    code, _, stderr = run_cli(["fit", *STEADY, "--out", str(out), *extra])
    assert code == 2
    lines = [line for line in stderr.splitlines() if "error:" in line]
    assert len(lines) == 1 and message in lines[0], stderr
    assert not out.exists()


@pytest.mark.parametrize("content, message", [
    ("speed_rpm,pressure_bar,eccentricity_mm,flow_lpm\n1000,10,0.2,0.1\n2000,10,0.2,abc\n",
     "row 3, column 'flow_lpm': expected a number"),
    ("time_s,x_mm\n0,0\n1,1\n", "match no kind"),
    ("", "empty"),
])
def test_bad_csv_exit_2(tmp_path, content, message):
    bad = tmp_path / "bad.csv"
    bad.write_text(content)
    out = tmp_path / "out"
    code, _, stderr = run_cli(["fit", STEADY[0], str(bad), "--out", str(out)])
    assert code == 2 and message in stderr and str(bad) in stderr
    assert not out.exists()


def test_failed_fit_writes_nothing(tmp_path):
    # A fixed value that overflows the delivered flow: every residual is inf (a NaN/inf fit).
    out = tmp_path / "out"
    code, stdout, stderr = run_cli(["fit", *STEADY, "--out", str(out), "--fix", "S_p=1e308"])
    assert code == 1 and "the fit failed" in stderr and "Nothing written" in stderr
    assert not (out / "params.json").exists() and stdout == ""


def test_fit_error_writes_nothing(tmp_path, monkeypatch):
    import identification.fit as fit_module

    def failing(*args, **kwargs):
        raise fit_module.FitError("the residuals or the Jacobian are NaN/inf at the optimum")

    monkeypatch.setattr(fit_module, "fit", failing)
    out = tmp_path / "out"
    out.mkdir()  # an empty existing directory is accepted
    code, _, stderr = run_cli(["fit", *STEADY, "--out", str(out)])
    assert code == 1 and "NaN/inf at the optimum" in stderr
    assert list(out.iterdir()) == []


def test_not_converged_is_written_and_flagged(tmp_path, monkeypatch):
    import identification.fit as fit_module
    from identification.fit.optimize import FIT_TOLERANCES

    real = fit_module.fit
    # No stopping on the predicted decrement: two iterations cannot meet the other criteria.
    monkeypatch.setattr(fit_module, "fit", lambda *a, **k: real(*a, tol=dataclasses.replace(FIT_TOLERANCES, max_iter=2, decrement=0.0), **k))
    out = tmp_path / "out"
    code, stdout, stderr = run_cli(["fit", *STEADY, "--out", str(out)])
    assert code == 0
    doc = strict_json(out / "params.json")
    assert doc["converged"] is False and doc["status"] == "max_iter"
    assert any("did not converge" in w for w in doc["warnings"])
    assert "did NOT converge" in stderr and "NOT CONVERGED" in stdout
    assert "did NOT converge" in (out / "report.md").read_text()


def test_a_stalled_fit_is_written_and_flagged_as_stalled(tmp_path, monkeypatch):
    import identification.fit as fit_module
    from identification.fit.optimize import FIT_TOLERANCES

    real = fit_module.fit
    # Steps capped far below xtol: no progress possible, and no minimum certified (issue 23).
    monkeypatch.setattr(fit_module, "fit", lambda *a, **k: real(*a, tol=dataclasses.replace(FIT_TOLERANCES, max_step=1e-12), **k))
    out = tmp_path / "out"
    code, stdout, stderr = run_cli(["fit", *STEADY, "--out", str(out)])
    assert code == 0
    doc = strict_json(out / "params.json")
    assert doc["converged"] is False and doc["status"] == "stalled"
    assert "fit stalled:" in stderr and "fit converged" not in stderr and "NOT CONVERGED (stalled)" in stdout
    assert "the fit stalled" in (out / "report.md").read_text()


@pytest.mark.slow
def test_transient_end_to_end(tmp_path):
    # A 20 ms valve step at 10 kHz made with C_d and b_v off their defaults, the other
    # parameters at their defaults (so that fitting two parameters can reach the truth).
    truth = {"C_d": 0.66, "b_v": 650.0}
    cols = synthetic.valve_step_columns(Params().replace(**truth), duration=0.02, dt=1e-5)
    cols = synthetic.add_noise(cols, synthetic.NOISE, np.random.default_rng(3))
    # NaN in p_bar on 1 % of the rows (issue 38): missing samples, left out and counted.
    cols["p_bar"] = np.where(np.isin(np.arange(201), [57, 140]), np.nan, cols["p_bar"])
    path = synthetic.write_csv(tmp_path / "step.csv", cols)
    path.write_text(path.read_text().replace(",,", ",NaN,"))  # as NaN, not blank
    out = tmp_path / "out"
    code, stdout, stderr = run_cli(["fit", str(path), "--out", str(out), "--free", "C_d,b_v", "--dt", "1e-5",
                                    "--sigma", "p_bar=0.05"])
    assert code == 0, stderr
    doc = strict_json(out / "params.json")
    check_document(doc, {"C_d", "b_v"})
    assert doc["datasets"][0]["kind"] == "transient" and doc["datasets"][0]["rows"] == 201
    assert doc["samples_per_channel"] == {"y_mm": 201, "p_bar": 199, "e_mm": 201}
    assert doc["datasets"][0]["samples"] == {"y_mm": 201, "p_bar": 199, "e_mm": 201}
    assert "p_bar (199 of 201 samples present)" in stderr and ",NaN," in path.read_text()
    assert set(doc["sigma"]) == {"y_mm", "p_bar", "e_mm"}
    assert doc["sigma_source"] == {"y_mm": "estimated", "p_bar": "given", "e_mm": "estimated"}
    assert doc["sigma"]["p_bar"] == pytest.approx(0.05, rel=1e-12)
    # 201 samples per channel estimate the noise to about +-5 % (1 sigma)
    assert doc["sigma"]["y_mm"] == pytest.approx(synthetic.NOISE["y_mm"], rel=0.25)
    assert doc["sigma"]["e_mm"] == pytest.approx(synthetic.NOISE["e_mm"], rel=0.25)
    for name, value in truth.items():
        e = doc["parameters"][name]
        assert abs(e["value"] - value) < 4 * e["stderr"], (name, e)
    for name in ("fit_step.png", "residuals_step.png", "cost_history.png", "report.md"):
        assert (out / name).stat().st_size > 1000
    assert "transient" in (out / "report.md").read_text()
    assert re.search(r"^C_d +0\.6", stdout, re.M)


def test_a_steady_curve_with_a_missing_flow_fits_and_counts_its_samples(tmp_path):
    """Issue 38: a blank flow_lpm cell is a missing sample: the fit uses the others, and the
    counts say so (params.json, report.md, the progress line)."""
    lines = Path(STEADY[0]).read_text().splitlines()
    head = next(k for k, line in enumerate(lines) if line and not line.startswith("#"))
    lines[head + 3] = lines[head + 3].rsplit(",", 1)[0] + ","
    gappy = tmp_path / "flow_vs_speed.csv"
    gappy.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    code, _, stderr = run_cli(["fit", str(gappy), STEADY[1], "--out", str(out)])
    assert code == 0, stderr
    doc = strict_json(out / "params.json")
    assert doc["samples_per_channel"] == {"flow_lpm": 13 + 13}
    assert [d["samples"] for d in doc["datasets"]] == [{"flow_lpm": 13}, {"flow_lpm": 13}]
    assert "measures flow_lpm (13 of 14 samples present)" in stderr
    md = (out / "report.md").read_text()
    assert "flow_lpm has 13 of 14 samples" in md and "flow_lpm (13 samples present)" in md


def test_compilation_cache_dir_follows_the_environment(monkeypatch, tmp_path):
    """`ieha` keeps compiled programs in ~/.cache/ieha-jax/xla unless IEHA_CACHE_DIR says
    otherwise; an empty value or "off" turns the cache off."""
    from identification.cli import compilation_cache_dir

    monkeypatch.delenv("IEHA_CACHE_DIR", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert compilation_cache_dir() == str(tmp_path / ".cache" / "ieha-jax" / "xla")
    monkeypatch.setenv("IEHA_CACHE_DIR", str(tmp_path / "c"))
    assert compilation_cache_dir() == str(tmp_path / "c")
    for off in ("", "off", "OFF"):
        monkeypatch.setenv("IEHA_CACHE_DIR", off)
        assert compilation_cache_dir() is None


def test_start_from_a_previous_fit_and_from_a_name_value_file(steady_run, tmp_path):
    """``--start`` (issue 24): a previous fit's params.json is its own optimum, so the fit
    from it stops at once at the same values (within the 0.01 standard errors that the
    stopping test leaves); a {"name": value} file far off starts there (its first start
    says so) and reaches the same optimum."""
    _, first, _, _ = steady_run
    before = strict_json(first / "params.json")
    out = tmp_path / "again"
    code, _, stderr = run_cli(["fit", *STEADY, "--out", str(out), "--start", str(first / "params.json")])
    assert code == 0, stderr
    doc = strict_json(out / "params.json")
    for n in ("K_leak", "omega_c"):
        moved = abs(doc["parameters"][n]["value"] - before["parameters"][n]["value"])
        assert moved <= 0.011 * before["parameters"][n]["stderr"], (n, moved)
        assert doc["starts"][0]["start"][n] == pytest.approx(before["parameters"][n]["value"], rel=1e-9)
    assert doc["iterations"] < before["iterations"] or before["iterations"] <= 2
    assert "--start" in doc["command"]
    far = tmp_path / "far.json"
    far.write_text(json.dumps({"omega_c": 100.0}))
    out2 = tmp_path / "far"
    code, _, stderr = run_cli(["fit", *STEADY, "--out", str(out2), "--start", str(far)])
    assert code == 0, stderr
    doc2 = strict_json(out2 / "params.json")
    assert doc2["starts"][0]["start"]["omega_c"] == pytest.approx(100.0)
    assert doc2["parameters"]["omega_c"]["value"] == pytest.approx(before["parameters"]["omega_c"]["value"],
                                                                   rel=1e-3)


def test_start_file_that_cannot_be_read_exits_2(tmp_path):
    code, _, stderr = run_cli(["fit", *STEADY, "--out", str(tmp_path / "o"), "--start", str(tmp_path / "nope.json")])
    assert code == 2 and "--start" in stderr


def test_a_design_file_sets_the_step_and_a_coarser_dt_is_warned_of(tmp_path):
    """--design DESIGN.json (issue 25, item 3): the fit runs at the step the design's
    predictions were computed at (its fit_dt_s), recorded in params.json; a coarser --dt is
    kept but warned of, naming the design's step; a finer one is not."""
    design = tmp_path / "design.json"
    design.write_text(json.dumps({"fit_dt_s": 2.5e-6, "criterion": "E"}))
    out = tmp_path / "taken"
    code, _, stderr = run_cli(["fit", *STEADY, "--out", str(out), "--design", str(design)])
    assert code == 0, stderr
    doc = strict_json(out / "params.json")
    assert doc["dt"] == pytest.approx(2.5e-6)
    assert "--design" in doc["command"] and "2.5e-06" in doc["command"]
    assert "dt = 2.5e-06 s from" in stderr
    code, _, stderr = run_cli(["fit", *STEADY, "--out", str(tmp_path / "coarse"), "--design", str(design),
                               "--dt", "5e-6"])
    assert code == 0, stderr
    assert "coarser than the 2.5e-06 s" in stderr and strict_json(tmp_path / "coarse" / "params.json")["dt"] == 5e-6
    code, _, stderr = run_cli(["fit", *STEADY, "--out", str(tmp_path / "fine"), "--design", str(design),
                               "--dt", "1e-6"])
    assert code == 0 and "coarser" not in stderr


@pytest.mark.parametrize("content, message", [
    (None, "cannot read it"),
    ("{not json", "not JSON"),
    ('{"criterion": "E"}', "positive \"fit_dt_s\""),
    ('{"fit_dt_s": -1}', "positive \"fit_dt_s\""),
])
def test_a_bad_design_file_exits_2_naming_it(tmp_path, content, message):
    design = tmp_path / "design.json"
    if content is not None:
        design.write_text(content)
    out = tmp_path / "out"
    code, _, stderr = run_cli(["fit", *STEADY, "--out", str(out), "--design", str(design)])
    assert code == 2 and message in stderr and str(design) in stderr, stderr
    assert not out.exists()


def test_mechanism_variants_end_to_end(tmp_path):
    """``--mechanisms`` frees the variants' parameters, params.json names the variants and
    gives their values, the inactive variant is score-tested, and ``ieha simulate`` loads
    the file with its variant (issue 36)."""
    out = tmp_path / "variants"
    code, stdout, stderr = run_cli(["fit", *STEADY, "--out", str(out), "--mechanisms", "turbulent_leak"])
    assert code == 0, stderr
    doc = strict_json(out / "params.json")
    check_document(doc, {"K_leak", "omega_c", "K_t"}, ("turbulent_leak",))
    assert doc["covariance"]["transforms"]["K_t"] == {"kind": "scaled", "scale": 1e-10}
    assert set(doc["variant_tests"]) == {"fill_exponent"}  # stribeck needs a trace
    assert "--mechanisms" in doc["command"] and "score tests of fill_exponent" in stderr
    code, _, stderr = run_cli(["fit", *STEADY, "--out", str(tmp_path / "bad"), "--mechanisms", "stiction"])
    assert code == 2 and "stiction" in stderr and "stribeck" in stderr
    code, _, stderr = run_cli(["fit", *STEADY, "--out", str(tmp_path / "bad2"), "--free", "K_leak,K_t"])
    assert code == 2 and "--mechanisms" in stderr
    from identification.data.params_io import read_params
    p = read_params(out / "params.json")
    assert p.mechanisms == ("turbulent_leak",) and p.K_t == doc["parameters"]["K_t"]["value"]
