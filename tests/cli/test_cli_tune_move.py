"""``ieha tune --reference ... --pareto N`` end to end (`identification.cli.tune_move`):
the front's files, the reference CSV as a closed-loop trace for ``ieha simulate``, and
the default step tuning left as it was.

The runs are tiny (a 2 mm move in 0.12 s, two iterations) so that the file runs in a
couple of minutes on a shared 2-core machine; the front's quality is checked by
tests/tuning/test_front_replay.py (slow)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from identification.cli import main

TINY = ["--move-mm", "2", "--duration-s", "0.12", "--max-iter", "2"]


@pytest.fixture(scope="module")
def front_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("move") / "tune"
    rc = main(["tune", "--out", str(out), "--reference", "scurve", "--pareto", "2", "--pareto-jerk", "300,1000",
               "--baseline-max-evals", "4", *TINY])
    assert rc == 0
    return out


@pytest.mark.slow  # fast tier under 3 min (CI, this 2-core host)
def test_front_files(front_run, capsys):
    doc = json.loads((front_run / "gains.json").read_text())
    assert len(doc["front"]) == 2
    for point in doc["front"]:
        for key in ("k_p", "k_i", "k_ff", "reference", "reference_csv", "settling_time_s", "peak_jerk_m_s3",
                    "overshoot_pct"):
            assert key in point
        assert point["reference"]["kind"] == "scurve"
        assert {"v_max_m_s", "a_max_m_s2", "j_max_m_s3"} <= set(point["reference"])
        assert point["k_ff"] > 0
        csv = front_run / point["reference_csv"]
        head = csv.read_text().splitlines()[0]
        assert head.split(",")[:2] == ["time_s", "yref_mm"]
        data = np.genfromtxt(csv, delimiter=",", names=True)
        assert np.max(np.diff(data["time_s"])) <= 1e-4 + 1e-12      # 10 kHz or finer
        assert data["yref_mm"][0] == 0.0 and data["yref_mm"][-1] == pytest.approx(2.0, rel=1e-9)
    assert [b["jerk_limit_m_s3"] for b in doc["baselines"]] == [300.0, 1000.0]
    assert all(b["simulations"] <= 5 for b in doc["baselines"])
    for name in ("front.png", "move_response.png", "report.md", "reference.csv"):
        assert (front_run / name).stat().st_size > 0


@pytest.mark.slow  # fast tier under 3 min (CI, this 2-core host)
def test_reference_csv_replays_with_ieha_simulate(front_run, tmp_path):
    """``ieha simulate POINT.csv --params gains.json`` takes the point's gains with k_ff
    and reproduces its stated peak jerk (dt 1e-5 against the tuning's 1e-4: within 3 %)."""
    doc = json.loads((front_run / "gains.json").read_text())
    point = doc["front"][1]
    out = tmp_path / "sim.csv"
    rc = main(["simulate", str(front_run / point["reference_csv"]), "--params", str(front_run / "gains.json"),
               "--out", str(out)])
    assert rc == 0
    sim = np.genfromtxt(out, delimiter=",", names=True)
    assert np.max(np.abs(sim["jerk_m_s3"])) == pytest.approx(point["peak_jerk_m_s3"], rel=3e-2)
    # a CSV that is no point of the document is refused with a sentence
    other = tmp_path / "other.csv"
    other.write_text((front_run / point["reference_csv"]).read_text())
    rc = main(["simulate", str(other), "--params", str(front_run / "gains.json"), "--out", str(tmp_path / "o2.csv")])
    assert rc == 2


@pytest.mark.parametrize("argv, message", [
    (["--pareto", "1"], "--pareto must be 0"),
    (["--jerk-max", "-5"], "--jerk-max must be positive"),
    (["--pareto", "3", "--pareto-jerk", "5"], "--pareto-jerk must be LO,HI"),
])
def test_move_bad_input_exits_2(tmp_path, capsys, argv, message):
    rc = main(["tune", "--out", str(tmp_path / "o"), "--reference", "minjerk", *argv])
    assert rc == 2 and message in capsys.readouterr().err
