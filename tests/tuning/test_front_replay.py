"""The front of ``ieha tune --pareto`` replayed in the independent numpy implementation of
MODEL.md (tests/reference_numpy.py with k_ff; tests/tuning/replay.py): the issue's
"done when" on the nominal model, 10 mm, X_max 1 mm, no load.

Slow: it runs the front (two full tunings, jerk <= 200 and <= 1,100 m/s^3, 0.6 s moves,
at the tuning's coarsest step, 0.2 ms: 334 s alone on the 2-core host, where the 0.1 ms
front took 451 s in a slow-tier run; the replay is scipy's, independent of it) and replays each point from the files the command wrote (its reference CSV and
parameter file) with scipy's Radau. ``IEHA_FRONT_DIR=DIR`` replays an existing run's
DIR/gains.json instead of running one (e.g. the run of docs/tuning.md).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from identification.cli import main
from replay import replay_move

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def front_dir(tmp_path_factory):
    given = os.environ.get("IEHA_FRONT_DIR")
    if given:
        return Path(given)
    out = tmp_path_factory.mktemp("front") / "tune"
    rc = main(["tune", "--out", str(out), "--move-mm", "10", "--reference", "scurve", "--duration-s", "0.6",
               "--pareto", "2", "--pareto-jerk", "200,1100", "--baseline", "none", "--dt-s", "2e-4"])
    assert rc == 0
    return out


@pytest.fixture(scope="module")
def replays(front_dir):
    doc = json.loads((front_dir / "gains.json").read_text())
    out = []
    for point in doc["front"]:
        data = np.genfromtxt(front_dir / point["reference_csv"], delimiter=",", names=True)
        params = json.loads((front_dir / point["params_json"]).read_text())
        gains = {k: params[k] for k in ("k_p", "k_i", "k_ff", "X_max")}
        move = doc["scenario"]["move_m"]
        r = replay_move(data["time_s"], data["yref_mm"] * 1e-3, gains, move, F_c=data["fc_N"])
        out.append((point, r["metrics"]))
    return doc, out


def test_stated_values_match_the_replay(replays):
    """Each point's stated settling time and peak jerk within 5 % of the replay (the
    issue's criterion; measured: 1e-6 and 3e-4 on the tuning's points), overshoot within
    0.05 percentage points."""
    _, points = replays
    for point, m in points:
        assert point["settling_time_s"] == pytest.approx(m["settling_time"], rel=0.05)
        assert point["peak_jerk_m_s3"] == pytest.approx(m["peak_jerk"], rel=0.05)
        assert point["overshoot_pct"] == pytest.approx(m["overshoot"], abs=0.05)


def test_front_meets_the_issue(replays):
    """Replayed: a point within 1.3x the minimum-time bound at a peak jerk <= 1,100 m/s^3
    and one within 1.6x at <= 200, both with overshoot <= 1 %."""
    doc, points = replays
    bound = doc["bound"]["bang_reach_time"]

    def ok(jerk, ratio):
        return any(m["peak_jerk"] <= jerk and m["settling_time"] <= ratio * bound and m["overshoot"] <= 1.0
                   for _, m in points)

    assert ok(1100.0, 1.3)
    assert ok(200.0, 1.6)
