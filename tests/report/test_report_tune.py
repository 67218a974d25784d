"""The files of a tuning run: gains.json document, report.md, comparison table and plots
(`identification.report.tune`).

No simulation: the run is assembled from hand-made results (the end-to-end case, with
simulations, is tests/tuning/test_tuning.py's `test_cli_end_to_end`).
"""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from identification.report import tune as report
from identification.report.tune_plots import plot_cost_history, plot_robust
from identification.tuning import (SEED_GAINS, BaselineResult, CostWeights, IterationRecord, StepScenario,
                                   TuneResult)
from identification.tuning.evaluate import GainsRun, RobustSpread, SetResponses
from ieha_jax import Params

SCENARIO = StepScenario(y_step=2e-3, duration=0.2)
METRICS = {"rise_time": 0.05, "settling_time": math.inf, "reach_time": 0.08, "overshoot": 12.0,
           "steady_state_error": 1e-5, "peak_jerk": 4000.0, "peak_X": 4e-4}
BOUNDS = {"top_speed": 0.06, "min_travel_time": 0.033, "bang_rise_time": 0.028, "bang_reach_time": 0.034,
          "bang_travel_time": 0.033}


def _strict_json(text: str):
    def reject(name):
        raise AssertionError(f"non-finite number {name} in the JSON")
    return json.loads(text, parse_constant=reject)


def _result() -> TuneResult:
    hist = (IterationRecord(0, 0.01, 0.3, 10.0, 4.0, 1), IterationRecord(1, 0.1, 0.2, 2.0, 1.0, 4),
            IterationRecord(2, 0.2, 1e-5, 1.5, math.nan, 7))
    return TuneResult(0.2, 1e-5, 10.0, 1.5, hist, 7, True, "gradient below tolerance")


def _run(*, n_sets: int = 1, robust=None, baseline=None, force: float = 0.0) -> report.TuningRun:
    scenario = SCENARIO.replace(force=force)
    params = Params().replace(X_max=1e-3, k_p=SEED_GAINS[0], k_i=SEED_GAINS[1])
    seeds = {"seed": GainsRun("seed", 1e-3, None, 10.0, dict(METRICS)),
             "seed_xmax_1.5mm": GainsRun("seed_xmax_1.5mm", 1.5e-3, None, 10.0, dict(METRICS))}
    tuned_metrics = {**METRICS, "settling_time": 0.07, "overshoot": 0.1}
    if force:
        tuned_metrics.update(disturbance_peak=2e-3, recovery_time=math.inf)
        seeds["seed"].metrics.update(disturbance_peak=3e-3, recovery_time=math.inf)
    return report.TuningRun(
        model="nominal model (MODEL.md section 4)", params=params, scenario=scenario, weights=CostWeights(),
        bounds=dict(BOUNDS), seeds=seeds, result=_result(),
        tuned=GainsRun("tuned", 1e-3, None, 1.4, tuned_metrics), baseline=baseline, optimizer="lbfgs",
        gradient_wall_s=1.234, baseline_wall_s=0.5, n_sets=n_sets, robust=robust, robust_aggregate="max",
        robust_seed=3)


def _robust(n: int = 3) -> RobustSpread:
    t = SCENARIO.times()
    Y = np.outer(np.linspace(0.99, 1.01, n), 2e-3 * (1 - np.exp(-t / 0.02)))

    def responses(cost):
        return SetResponses(cost=np.asarray(cost), Y=Y, finite=np.ones(n, bool),
                            metrics=[{"settling_time": 0.05 + 0.01 * i, "overshoot": float(i)} for i in range(n)])

    return RobustSpread(t=t, seed=responses([10.0, 11.0, math.inf]), tuned=responses([1.0, 1.2, 1.1]))


def test_gains_document_is_strict_json_with_the_runs_numbers():
    grid = BaselineResult("grid", 0.3, 0.01, 1.6, 4, (5.0, math.inf, 1.6, 2.0))
    doc = report.gains_document(_run(n_sets=3, baseline=grid, robust=_robust()))
    doc = _strict_json(json.dumps(doc, allow_nan=True))  # NaN/inf became null
    assert (doc["kp"], doc["ki"]) == (0.2, 1e-5)
    assert doc["objective"]["definition"].endswith("(identification/tuning/cost.py docstring)")
    assert doc["objective"]["robust"] == {"sets": 3, "aggregate": "max", "seed": 3}
    assert doc["objective"]["after_nominal_model"] == 1.4
    assert doc["metrics"]["seed"]["settling_time"] is None
    # The seed's rows are named by their X_max; simulations count every parameter set.
    assert list(doc["baselines"]) == ["seed_xmax_1mm", "seed_xmax_1.5mm", "grid"]
    assert doc["baselines"]["seed_xmax_1mm"]["simulations"] == 3
    assert doc["baselines"]["grid"]["simulations"] == 12
    assert doc["baselines"]["grid"]["trace"] == [5.0, None, 1.6, 2.0]
    o = doc["optimizer"]
    assert (o["iterations"], o["evaluations"], o["simulations"]) == (2, 7, 21)
    assert o["history"][-1]["grad_norm"] is None and o["wall_time_s"] == 1.23
    assert doc["robust"]["seed"]["objective_max"] is None  # a set that did not stay finite
    assert doc["robust"]["tuned"] == {"objective_mean": pytest.approx(1.1), "objective_max": 1.2,
                                      "settling_time_max": 0.07, "overshoot_max": 2.0, "all_finite": True}
    assert doc["scenario"]["fc_time_s"] is None and doc["scenario"]["X_max_m"] == 1e-3


def test_report_sections_follow_the_run():
    doc = _strict_json(json.dumps(report.gains_document(_run()), allow_nan=True))
    text = report.render_report(doc, ["step_response.png", "cost_history.png"])
    heads = [line for line in text.splitlines() if line.startswith("#")]
    assert heads == ["# PI gain tuning (`ieha tune`)", "## Result", "## Step response", "## Baselines", "## Plots"]
    assert "| 2 % settling time [s] | not settled | 0.07 | 0.034 |" in text
    assert "integral gain went to (numerically) zero" in text  # k_i / k_p = 5e-5, no load
    assert "give the same response" in text  # equal objectives at X_max = 1 and 1.5 mm
    assert text.count("![") == 2 and report.PLOT_CAPTIONS["cost_history.png"] in text
    assert "force step" not in text

    doc = _strict_json(json.dumps(report.gains_document(_run(force=50.0, n_sets=3, robust=_robust())),
                                  allow_nan=True))
    text = report.render_report(doc, [])
    assert "## Robustness over the drawn parameter sets" in text
    assert "| force step: peak deviation [mm] | 3 | 2 | |" in text
    assert "integral gain" not in text and "Settling is measured up to the force step." in text
    assert "The objective is the max over 3 parameter sets" in text


def test_comparison_table_lists_every_method_and_metric():
    nm = BaselineResult("nelder-mead", 0.3, 0.01, math.nan, 40)
    doc = _strict_json(json.dumps(report.gains_document(_run(baseline=nm, force=50.0)), allow_nan=True))
    lines = report.comparison_table(doc).splitlines()
    assert lines[0].split() == ["method", "k_p", "[m/m]", "k_i", "[1/s]", "objective", "simulations"]
    assert lines[1].startswith("seed gains, X_max = 1 mm") and lines[2].startswith("seed gains, X_max = 1.5 mm")
    assert lines[3].split()[:2] == ["nelder-mead", "search"] and lines[3].split()[-2:] == ["-", "40"]
    assert lines[4].startswith("gradient (lbfgs, forward mode)") and lines[4].split()[-1] == "7"
    assert lines[5] == ""
    rows = {line.split()[0]: line.split()[2:] for line in lines[7:-1]}
    assert rows["settling_time"] == ["inf", "0.07", "0.034"]
    assert rows["steady_state_error"] == ["0.01", "0.01"]  # mm
    assert rows["recovery_time"] == ["inf", "inf"]
    assert lines[-1].endswith("travel at top speed 60 mm/s takes 0.033 s")


def test_plots_are_pngs(tmp_path):
    res = _result()
    grid = BaselineResult("grid", 0.3, 0.01, 1.6, 4, (5.0, math.inf, 1.6, 2.0))
    extra = SimpleNamespace(method="nelder-mead", trace=(9.0, 3.0, 1.7), simulations=3)
    for path in (plot_cost_history(tmp_path / "c.png", res, grid, n_sets=2, extra_baselines=[extra]),
                 plot_robust(tmp_path / "r.png", _robust(), SCENARIO)):
        assert open(path, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
