"""The front of ``ieha tune --pareto`` replayed in the independent numpy implementation of
MODEL.md (tests/reference_numpy.py with k_ff; tests/tuning/replay.py): the issue's
"done when" on the nominal model, 10 mm, X_max 1 mm, no load.

Slow: it runs the front (two full tunings, jerk <= 200 and <= 1,100 m/s^3, 0.6 s moves,
at the tuning's coarsest step, 0.2 ms) and replays each point from the files the command
wrote (its reference CSV and parameter file) with scipy's Radau, independent of the
tuning: 75 s alone on the 2-core host (the replay at `REPLAY_RTOL`; at 1e-6 the fixture
took 289 s in a slow-tier run). ``IEHA_FRONT_DIR=DIR`` replays an existing run's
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

REPLAY_RTOL = 1e-4
"""Radau's tolerance here, looser than `replay_move`'s 1e-6, which the 5 % criteria do not
need. Measured on a front of the same command (30 iterations a tuning): the jerk-200
point's replay took 25 s at 1e-4 against 257 s at 1e-6 (the jerk-1100 point 11 s against
13-28 s), its settling time, peak jerk and overshoot moving by 1e-5, 3e-6 and 1e-3 of
themselves."""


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
        r = replay_move(data["time_s"], data["yref_mm"] * 1e-3, gains, move, F_c=data["fc_N"], rtol=REPLAY_RTOL)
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
