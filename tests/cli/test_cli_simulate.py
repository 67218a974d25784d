"""``ieha simulate`` end to end (issue 2, item 5; `identification.cli.simulate`).

The traces are short (20 ms at 10 kHz) so that each run costs one compilation; runs in
this process share the compiled simulation (same dt and input shape), so only the first
open-loop and the first closed-loop run compile.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from identification.cli import main
from identification.cli.simulate import OUTPUT_COLUMNS
from identification.data.csv_files import load_trace
from ieha_jax import Params, simulate

N = 201  # 20 ms at 10 kHz
T = np.round(np.arange(N) * 1e-4, 10)


def write_trace(path: Path, *, closed_loop: bool) -> Path:
    """A valve step (open loop) or a position step (closed loop) against a ramping load."""
    fc = 20.0 + 500.0 * T
    speed = np.full(N, 3000.0)
    with open(path, "w") as fh:
        if closed_loop:
            fh.write("time_s,yref_mm,fc_N,speed_rpm\n")
            command = np.where(T >= 2e-3, 0.5, 0.0)
        else:
            fh.write("time_s,x_mm,fc_N,speed_rpm,y_mm\n")  # a measured column, ignored by simulate
            command = np.where(T >= 2e-3, 0.2, 0.0)
        for i in range(N):
            row = [repr(float(T[i])), f"{command[i]:g}", f"{fc[i]:g}", f"{speed[i]:g}"]
            if not closed_loop:
                row.append("0")
            fh.write(",".join(row) + "\n")
    return path


def read_output(path: Path) -> dict[str, np.ndarray]:
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    values = np.array([[float(c) for c in line.split(",")] for line in lines[1:]])
    return {name: values[:, i] for i, name in enumerate(header)}


def assert_same_channel(got, ref, what):
    # The file holds 12 significant digits; the reference is the same computation outside jit.
    scale = float(np.max(np.abs(ref)))
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-11 * scale, err_msg=what)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli_simulate")
    write_trace(d / "step.csv", closed_loop=False)
    write_trace(d / "closed.csv", closed_loop=True)
    return d


@pytest.fixture(scope="module")
def open_loop_run(workdir):
    out = workdir / "step_out.csv"
    assert main(["simulate", str(workdir / "step.csv"), "--out", str(out), "--plot", str(workdir / "step.png")]) == 0
    return out


def test_open_loop_matches_simulate(workdir, open_loop_run):
    out = read_output(open_loop_run)
    assert list(out) == list(OUTPUT_COLUMNS)
    trace = load_trace(workdir / "step.csv")
    np.testing.assert_array_equal(out["time_s"], trace.t)  # the input's times, exactly
    np.testing.assert_allclose(out["x_mm"], trace.X * 1e3, rtol=1e-12)

    traj = simulate(trace.inputs(), Params(), dt=1e-5)
    assert_same_channel(out["y_mm"], np.asarray(traj.state.Y) * 1e3, "y_mm")
    assert_same_channel(out["e_mm"], np.asarray(traj.state.E) * 1e3, "e_mm")
    assert_same_channel(out["p_bar"], np.asarray(traj.state.P_v) / 1e5, "p_bar")
    assert_same_channel(out["flow_lpm"], np.asarray(traj.Q) * 60000, "flow_lpm")
    assert_same_channel(out["v_mm_s"], np.asarray(traj.velocity) * 1e3, "v_mm_s")
    assert_same_channel(out["a_m_s2"], np.asarray(traj.acceleration), "a_m_s2")
    assert_same_channel(out["jerk_m_s3"], np.asarray(traj.jerk), "jerk_m_s3")
    # MODEL.md section 5: rest at the first sample, P_v balancing the load.
    assert out["y_mm"][0] == 0.0 and out["v_mm_s"][0] == 0.0
    assert out["p_bar"][0] == pytest.approx(20.0 / 2.35e-4 / 1e5, rel=1e-10)
    assert out["y_mm"][-1] > 0.01  # the step moved the payload


def test_plot_written(workdir, open_loop_run):
    png = (workdir / "step.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 20_000


def test_closed_loop_matches_simulate(workdir, capfd):
    out_path = workdir / "closed_out.csv"
    assert main(["simulate", str(workdir / "closed.csv"), "--out", str(out_path)]) == 0
    err = capfd.readouterr().err
    assert "compiling" in err and "simulating 2000 steps" in err and "done in" in err

    out = read_output(out_path)
    trace = load_trace(workdir / "closed.csv", require_measured=False)
    assert trace.closed_loop
    traj = simulate(trace.inputs(), Params(), dt=1e-5)
    assert_same_channel(out["y_mm"], np.asarray(traj.state.Y) * 1e3, "y_mm")
    assert_same_channel(out["x_mm"], np.asarray(traj.X) * 1e3, "x_mm (PI output)")
    assert out["e_mm"][0] == 0.0  # MODEL.md section 5: barrel centred
    assert out["x_mm"][-1] > 0.0 and out["y_mm"][-1] > 0.0


def test_params_overrides_both_forms(workdir, open_loop_run):
    plain, fit = workdir / "plain.json", workdir / "fit.json"
    plain.write_text(json.dumps({"b_v": 2000.0, "F_C": 1.0}))
    fit.write_text(json.dumps({"parameters": {"b_v": {"value": 2000.0, "stderr": 1.0, "free": True},
                                              "F_C": {"value": 1.0}}}))
    outs = []
    for name, path in (("plain", plain), ("fit", fit)):
        out = workdir / f"out_{name}.csv"
        assert main(["simulate", str(workdir / "step.csv"), "--out", str(out), "--params", str(path)]) == 0
        outs.append(read_output(out))
    np.testing.assert_array_equal(outs[0]["y_mm"], outs[1]["y_mm"])
    default = read_output(open_loop_run)
    # Other friction, other load pressure while the payload moves (MODEL.md section 3).
    assert np.max(np.abs(outs[0]["p_bar"] - default["p_bar"])) > 0.1


def test_refuses_to_overwrite(workdir, open_loop_run, capfd):
    before = open_loop_run.read_bytes()
    code = main(["simulate", str(workdir / "step.csv"), "--out", str(open_loop_run)])
    assert code == 2 and open_loop_run.read_bytes() == before
    assert "exists; pass --overwrite" in capfd.readouterr().err

    replaced = workdir / "replaced.csv"
    replaced.write_text("old\n")
    assert main(["simulate", str(workdir / "step.csv"), "--out", str(replaced), "--overwrite"]) == 0
    assert replaced.read_text().startswith("time_s,x_mm,")


def test_never_overwrites_the_input(workdir, capfd):
    src = workdir / "step.csv"
    before = src.read_bytes()
    assert main(["simulate", str(src), "--out", str(src), "--overwrite"]) == 2
    assert src.read_bytes() == before
    assert "is the input file" in capfd.readouterr().err


def test_non_finite_simulation_exits_1(workdir, capfd):
    bad = workdir / "rho0.json"
    bad.write_text(json.dumps({"rho": 0.0}))  # sqrt(2 / rho) = inf in the valve flow
    out = workdir / "nan_out.csv"
    assert main(["simulate", str(workdir / "step.csv"), "--out", str(out), "--params", str(bad)]) == 1
    assert not out.exists()
    assert "NaN or inf" in capfd.readouterr().err


def _bad_inputs(d: Path):
    good = (d / "step.csv").read_text().splitlines()
    non_numeric = list(good)
    non_numeric[6] = non_numeric[6].replace(",3000,", ",fast,")
    (d / "bad_cell.csv").write_text("\n".join(non_numeric) + "\n")
    (d / "steady.csv").write_text("speed_rpm,pressure_bar,eccentricity_mm,flow_lpm\n3000,10,0.1,0.2\n"
                                  "2000,10,0.1,0.1\n")
    (d / "syntax.json").write_text('{"C_d": 0.6,\n "b_v": }\n')
    (d / "unknown.json").write_text('{"C_dd": 0.6}')
    return {
        "non-numeric cell": (["bad_cell.csv"], ["bad_cell.csv, row 7, column 'speed_rpm'", "expected a number"]),
        "missing file": (["absent.csv"], ["absent.csv", "not found"]),
        "steady curve": (["steady.csv"], ["steady flow curve", "time_s"]),
        "params syntax": (["step.csv", "--params", str(d / "syntax.json")], ["syntax.json: line 2, column"]),
        "params unknown": (["step.csv", "--params", str(d / "unknown.json")], ["unknown parameter 'C_dd'"]),
        "params missing": (["step.csv", "--params", str(d / "none.json")], ["none.json", "cannot read"]),
    }


@pytest.mark.parametrize("case", ["non-numeric cell", "missing file", "steady curve", "params syntax",
                                  "params unknown", "params missing"])
def test_bad_input_exits_2(workdir, case, capfd):
    args, words = _bad_inputs(workdir)[case]
    out = workdir / "never.csv"
    assert main(["simulate", str(workdir / args[0]), "--out", str(out), *args[1:]]) == 2
    err = capfd.readouterr().err
    assert err.count("\n") == 1, err  # one line
    for w in words:
        assert w in err
    assert not out.exists()


@pytest.mark.parametrize("dt", ["0", "-1e-5", "nan", "fast"])
def test_bad_dt_exits_2(workdir, dt, capfd):
    with pytest.raises(SystemExit) as info:
        main(["simulate", str(workdir / "step.csv"), "--out", str(workdir / "never.csv"), "--dt", dt])
    assert info.value.code == 2
    assert "--dt" in capfd.readouterr().err


def test_console_script(workdir, open_loop_run):
    """The installed ``ieha`` entry point, in a fresh process, with another dt and a plot."""
    exe = Path(sys.executable).with_name("ieha")
    exe = str(exe) if exe.exists() else shutil.which("ieha")
    assert exe, "the ieha console script is not installed (pip install -e .)"
    out, png = workdir / "sub_out.csv", workdir / "sub.png"
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.run([exe, "simulate", str(workdir / "step.csv"), "--out", str(out), "--dt", "2e-5",
                           "--plot", str(png)], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    assert "simulating 1000 steps" in proc.stderr and proc.stdout == ""
    assert png.read_bytes().startswith(b"\x89PNG")
    coarse, fine = read_output(out), read_output(open_loop_run)
    # dt = 2e-5 against 1e-5 (SDIRK2, second order): close, not identical.
    y_range = np.ptp(fine["y_mm"])
    assert 0 < np.max(np.abs(coarse["y_mm"] - fine["y_mm"])) < 1e-3 * y_range
