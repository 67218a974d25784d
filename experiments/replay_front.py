"""Replay every point of an ``ieha tune --pareto`` run in the independent numpy model of
MODEL.md (tests/reference_numpy.py with k_ff, scipy's Radau) and print stated against
replayed settling time, peak jerk and overshoot (markdown).

    PYTHONPATH=. python experiments/replay_front.py DIR   # DIR/gains.json of the run
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path[:0] = [str(Path(__file__).resolve().parents[1] / "tests"),
                str(Path(__file__).resolve().parents[1] / "tests" / "tuning")]

from replay import replay_move  # noqa: E402


def main(folder: str) -> None:
    d = Path(folder)
    doc = json.loads((d / "gains.json").read_text())
    bound = doc["bound"]["bang_reach_time"]
    print("| jerk limit | settling stated / replay [ms] | x bound (replay) | peak jerk stated / replay [m/s^3] "
          "| overshoot stated / replay [%] |")
    print("|---|---|---|---|---|")
    for p in doc["front"]:
        data = np.genfromtxt(d / p["reference_csv"], delimiter=",", names=True)
        prm = json.loads((d / p["params_json"]).read_text())
        gains = {k: prm[k] for k in ("k_p", "k_i", "k_ff", "X_max")}
        m = replay_move(data["time_s"], data["yref_mm"] * 1e-3, gains, doc["scenario"]["move_m"],
                        F_c=data["fc_N"])["metrics"]
        print(f"| {p['jerk_limit_m_s3']:.0f} | {p['settling_time_s'] * 1e3:.2f} / {m['settling_time'] * 1e3:.2f} "
              f"| {m['settling_time'] / bound:.3f} | {p['peak_jerk_m_s3']:.1f} / {m['peak_jerk']:.1f} "
              f"| {p['overshoot_pct']:.3f} / {m['overshoot']:.3f} |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1])
