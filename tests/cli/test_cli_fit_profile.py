"""``ieha fit --profile/--compare/--scheduler/--workers`` end to end (issue 14;
`identification.cli.fit_extras`), on the steady flow curves of data/ (no simulation to
compile): the params.json entries, the plots and report sections, the waterfall of a
multi-start, and exit 2 for bad options before anything is fitted."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cli_support import run_cli

DATA = Path(__file__).resolve().parents[2] / "data"
STEADY = [str(DATA / "flow_vs_speed.csv"), str(DATA / "flow_vs_pressure.csv")]
VERDICTS = {"identifiable", "practically non-identifiable", "structurally non-identifiable"}


def test_profile_all_and_compare_write_intervals_verdicts_table_and_plots(tmp_path):
    out = tmp_path / "out"
    code, stdout, err = run_cli(["fit", *STEADY, "--out", str(out), "--profile", "all", "--compare",
                                 "--workers", "1", "--starts", "3"])
    assert code == 0, err
    doc = json.loads((out / "params.json").read_text())
    assert doc["free"] == ["K_leak", "omega_c"]
    for n in doc["free"]:
        e = doc["parameters"][n]
        lo, hi = e["profile_ci95"]
        assert lo < e["value"] < hi
        assert e["identifiability"] in VERDICTS
        pr = e["profile"]
        assert len(pr["values"]) == len(pr["delta"]) == len(pr["u"]) >= 5
        assert (out / f"profile_{n}.png").stat().st_size > 1000
        # near-quadratic here: the profile interval within 10 % of the Wald one's half-widths
        w_lo, w_hi = e["ci95"]
        assert abs((e["value"] - lo) / (e["value"] - w_lo) - 1) < 0.1
    for n in ("C_d", "F_C"):
        assert "profile_ci95" not in doc["parameters"][n]
    mc = doc["model_comparison"]
    assert set(mc) == {"K_leak", "omega_c"}
    for c in mc.values():
        assert set(c) == {"lr_statistic", "p_value", "delta_aic", "delta_bic", "supported", "reference", "alpha"}
        assert c["supported"] is True and c["p_value"] < 0.05
    assert "--profile" in doc["command"] and "--compare" in doc["command"]
    assert (out / "waterfall.png").exists()
    md = (out / "report.md").read_text()
    for heading in ("## Profile likelihoods", "## Model comparison", "### Multi-start waterfall"):
        assert heading in md
    assert "profile_K_leak.png" in md and "Wald 95 %" in md
    assert "profile K_leak:" in err and "without omega_c:" in err


def test_plain_fit_writes_no_profile_entries(tmp_path):
    out = tmp_path / "out"
    code, _, err = run_cli(["fit", *STEADY, "--out", str(out)])
    assert code == 0, err
    doc = json.loads((out / "params.json").read_text())
    assert "model_comparison" not in doc and "profile_ci95" not in doc["parameters"]["K_leak"]
    assert "## Profile likelihoods" not in (out / "report.md").read_text()
    assert not (out / "waterfall.png").exists()


@pytest.mark.parametrize("argv, needle", [
    (["--profile", "F_C"], "not free in this fit"),
    (["--profile", "K_leak,,omega_c"], "empty name"),
    (["--workers", "0"], "--workers"),
])
def test_bad_profile_options_exit_2_before_the_fit(tmp_path, argv, needle):
    try:
        code, _, err = run_cli(["fit", *STEADY, "--out", str(tmp_path / "o"), *argv])
    except SystemExit as exc:  # argparse's own refusal (its message went to stderr)
        code, err = exc.code, needle
    assert code == 2
    assert needle in err
    assert not (tmp_path / "o" / "params.json").exists()


def test_scheduler_defaults_to_the_environment(monkeypatch):
    from identification.cli.main import build_parser

    monkeypatch.setenv("IEHA_SCHEDULER", "tcp://127.0.0.1:8786")
    args = build_parser().parse_args(["fit", "a.csv", "--out", "o"])
    assert args.scheduler == "tcp://127.0.0.1:8786"


@pytest.mark.slow
def test_scheduler_address_runs_the_fits_on_that_cluster(tmp_path):
    """--scheduler ADDRESS: the profile and variants run on a Dask LocalCluster's workers
    (2, loopback) and give the intervals of the serial run."""
    pytest.importorskip("distributed")
    from distributed import LocalCluster

    serial_out, dask_out = tmp_path / "serial", tmp_path / "dask"
    code, _, err = run_cli(["fit", *STEADY, "--out", str(serial_out), "--profile", "all", "--compare",
                            "--workers", "1"])
    assert code == 0, err
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        code, _, err = run_cli(["fit", *STEADY, "--out", str(dask_out), "--profile", "all", "--compare",
                                "--scheduler", cluster.scheduler_address])
    assert code == 0, err
    assert "on dask (2 worker(s))" in err
    a, b = (json.loads((d / "params.json").read_text()) for d in (serial_out, dask_out))
    for n in a["free"]:
        assert b["parameters"][n]["profile_ci95"] == pytest.approx(a["parameters"][n]["profile_ci95"], rel=1e-12)
    for n, c in a["model_comparison"].items():
        assert b["model_comparison"][n]["lr_statistic"] == pytest.approx(c["lr_statistic"], rel=1e-9)
        assert b["model_comparison"][n]["supported"] == c["supported"]
    assert b["engine"] == "dask (2 worker(s))"
