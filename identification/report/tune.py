"""The files of a tuning run (``ieha tune``, issue 4): gains.json, report.md, the plots,
and the comparison table the command prints.

Everything here reads a `TuningRun` (what the CLI computed with `identification.tuning`)
or the gains.json document built from it; nothing computes a simulation. The gains are
read in SI units (issue 5): X = k_p e + k_i z, e in m, z in m s (MODEL.md section 4).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..data.params_io import write_json_atomic, write_text_atomic
from ..tuning import METRIC_UNITS, SEED_GAINS
from .common import json_number
from .tune_plots import plot_cost_history, plot_disturbance, plot_landscape, plot_robust, plot_step_responses

if TYPE_CHECKING:
    from ieha_jax import Params

    from ..tuning import BaselineResult, CostWeights, StepScenario, TuneResult
    from ..tuning.evaluate import GainsRun, RobustSpread

COST_DEFINITION = ("J = track*ITAE + overshoot*J_os + effort*J_effort + jerk*J_jerk "
                   "(identification/tuning/cost.py docstring)")
"""gains.json's ``objective.definition``: where the cost is defined."""

PLOT_CAPTIONS = {
    "step_response.png": "Step responses, seed's gains against tuned gains: position Y, spool command X, "
                         "eccentricity E, load pressure P_v, payload jerk; right column: the first instants.",
    "cost_history.png": "Objective per iteration, and the best objective against the number of simulations "
                        "for gradient tuning and the derivative-free baseline.",
    "landscape.png": "The objective over the gains (grid search) with the optimiser's path.",
    "robust.png": "Position responses on every drawn parameter set.",
    "disturbance.png": "Rejection of the force step by the tuned gains: position error, spool command, "
                       "eccentricity and load pressure around the step.",
}


@dataclasses.dataclass(frozen=True)
class TuningRun:
    """What a tuning run computed: the files of `write_outputs` are made from it."""

    model: str
    """Where the model came from: the --params file, or the nominal model of MODEL.md."""
    params: Params
    """The nominal model with the run's X_max and the seed's gains."""
    scenario: StepScenario
    weights: CostWeights
    bounds: dict[str, float]
    """`tuning.travel_bounds` of the scenario."""
    seeds: dict[str, GainsRun]
    """The seed's gains at each X_max (`tuning.evaluate.seed_runs`), "seed" first."""
    result: TuneResult
    """The gradient tuning."""
    tuned: GainsRun
    """The tuned gains on the nominal model."""
    baseline: BaselineResult | None
    """The derivative-free baseline, or None."""
    optimizer: str
    """``"lbfgs"`` or ``"adam"``."""
    gradient_wall_s: float
    baseline_wall_s: float
    n_sets: int = 1
    """Parameter sets the objective averages over (1: the nominal model only)."""
    robust: RobustSpread | None = None
    robust_aggregate: str = "mean"
    robust_seed: int = 0


# --------------------------------------------------------------------------------------
# gains.json
# --------------------------------------------------------------------------------------
def _json_metrics(m: dict) -> dict:
    return {k: json_number(v) for k, v in m.items()}


def _seed_baselines(run: TuningRun) -> dict[str, Any]:
    return {"seed_xmax_%gmm" % (s.X_max * 1e3): {
        "kp": SEED_GAINS[0], "ki": SEED_GAINS[1], "X_max": s.X_max, "objective": json_number(s.cost),
        "simulations": run.n_sets, "metrics": _json_metrics(s.metrics)} for s in run.seeds.values()}


def _optimizer_entry(run: TuningRun) -> dict[str, Any]:
    res, n_sets = run.result, run.n_sets
    return {
        "method": run.optimizer, "iterations": len(res.history) - 1, "evaluations": res.simulations,
        "simulations": res.simulations * n_sets, "converged": res.converged, "reason": res.reason,
        "wall_time_s": round(run.gradient_wall_s, 2),
        "history": [{"iteration": r.iteration, "kp": r.kp, "ki": r.ki, "objective": json_number(r.cost),
                     "grad_norm": json_number(r.grad_norm), "simulations": r.simulations * n_sets}
                    for r in res.history],
    }


def _robust_entry(robust: RobustSpread) -> dict[str, Any]:
    return {label: {"objective_mean": json_number(np.mean(r.cost)), "objective_max": json_number(np.max(r.cost)),
                    "settling_time_max": json_number(max(m["settling_time"] for m in r.metrics)),
                    "overshoot_max": json_number(max(m["overshoot"] for m in r.metrics)),
                    "all_finite": bool(np.all(r.finite))}
            for label, r in (("seed", robust.seed), ("tuned", robust.tuned))}


def gains_document(run: TuningRun) -> dict:
    """The gains.json document: tuned gains, objective, metrics, bounds, baselines, history."""
    res, sc, n_sets = run.result, run.scenario, run.n_sets
    doc = {
        "kp": res.kp,
        "ki": res.ki,
        "units": {"kp": "m/m (m of spool per m of error)", "ki": "1/s (m of spool per m s of integrated error)",
                  **{f"metrics.{k}": u for k, u in METRIC_UNITS.items()}},
        "objective": {
            "before": json_number(res.cost_before),
            "after": json_number(res.cost_after),
            "definition": COST_DEFINITION,
            "weights": run.weights.as_dict(),
            "robust": None if n_sets == 1 else {"sets": n_sets, "aggregate": run.robust_aggregate,
                                                "seed": run.robust_seed},
            "after_nominal_model": json_number(run.tuned.cost),
        },
        "metrics": {"seed": _json_metrics(run.seeds["seed"].metrics), "tuned": _json_metrics(run.tuned.metrics)},
        "bound": _json_metrics(run.bounds),
        "baselines": _seed_baselines(run),
        "optimizer": _optimizer_entry(run),
        "scenario": {"yref_m": sc.y_step, "duration_s": sc.duration, "fc_N": sc.force,
                     "fc_time_s": sc.t_force if sc.force else None, "fc_ramp_s": sc.force_ramp,
                     "X_max_m": float(run.seeds["seed"].X_max), "dt_s": sc.dt, "sample_dt_s": sc.sample_dt,
                     "anti_windup": sc.anti_windup},
        "model": run.model,
    }
    bl = run.baseline
    if bl is not None:
        doc["baselines"][bl.method] = {
            "kp": bl.kp, "ki": bl.ki, "objective": json_number(bl.cost), "simulations": bl.simulations * n_sets,
            "wall_time_s": round(run.baseline_wall_s, 2), "trace": [json_number(v) for v in bl.trace]}
    if run.robust is not None:
        doc["robust"] = _robust_entry(run.robust)
    return doc


# --------------------------------------------------------------------------------------
# The comparison on stdout
# --------------------------------------------------------------------------------------
_COMPARED_METRICS = [("rise_time", "s", 1, "bang_rise_time"), ("settling_time", "s", 1, "bang_reach_time"),
                     ("overshoot", "%", 1, None), ("steady_state_error", "mm", 1e3, None),
                     ("peak_jerk", "m/s^3", 1, None), ("peak_X", "mm", 1e3, None)]
_DISTURBANCE_METRICS = [("disturbance_peak", "mm", 1e3, None), ("recovery_time", "s", 1, None)]


def _method_lines(doc: dict) -> list[str]:
    rows = []
    for k, v in doc["baselines"].items():
        name = (f"seed gains, X_max = {v['X_max'] * 1e3:g} mm" if k.startswith("seed") else f"{k} search")
        rows.append((name, v["kp"], v["ki"], v["objective"], v["simulations"]))
    o = doc["optimizer"]
    rows.append((f"gradient ({o['method']}, forward mode)", doc["kp"], doc["ki"], doc["objective"]["after"],
                 o["simulations"]))
    w = max(len(r[0]) for r in rows)
    lines = [f"{'method':<{w}}  {'k_p [m/m]':>11}  {'k_i [1/s]':>11}  {'objective':>14}  {'simulations':>11}"]
    for name, kp, ki, J, n in rows:
        lines.append(f"{name:<{w}}  {kp:>11.5g}  {ki:>11.5g}  {('%.9g' % J) if J is not None else '-':>14}  {n:>11d}")
    return lines


def _metric_lines(doc: dict) -> list[str]:
    m_s, m_t, b = doc["metrics"]["seed"], doc["metrics"]["tuned"], doc["bound"]
    lines = [f"{'metric':<24}  {'seed':>11}  {'tuned':>11}  {'fastest':>11}"]
    keys = _COMPARED_METRICS + (_DISTURBANCE_METRICS if "disturbance_peak" in m_t else [])

    def f(v, scale):
        return "inf" if v is None else f"{v * scale:.4g}"

    for key, unit, scale, bkey in keys:
        lines.append(f"{key + ' [' + unit + ']':<24}  {f(m_s.get(key), scale):>11}  {f(m_t.get(key), scale):>11}  "
                     f"{f(b.get(bkey), scale) if bkey else '':>11}")
    lines.append(f"fastest: the barrel on its end stop from t = 0 (simulated); travel at top speed "
                 f"{b['top_speed'] * 1e3:.4g} mm/s takes {b['min_travel_time']:.4g} s")
    return lines


def comparison_table(doc: dict) -> str:
    """Gradient tuning against the baselines: gains, objective, simulations; then the metrics."""
    return "\n".join(_method_lines(doc) + [""] + _metric_lines(doc))


# --------------------------------------------------------------------------------------
# report.md
# --------------------------------------------------------------------------------------
def _fmt(x, unit: str = "", digits: int = 4) -> str:
    """A number for a table cell (the unit is in the column header); ``unit`` "s" marks a
    time, whose None (inf) reads "not settled"."""
    if x is None:
        return "not settled" if unit == "s" else "n/a"
    return f"{x:.{digits}g}"


def _mm(x):
    return None if x is None else x * 1e3


def _header_section(doc: dict) -> list[str]:
    sc = doc["scenario"]
    return [
        "# PI gain tuning (`ieha tune`)",
        "",
        f"Model: {doc['model']}. Scenario: a {sc['yref_m'] * 1e3:g} mm position step at t = 0"
        + (f", then a {sc['fc_N']:g} N force step at {sc['fc_time_s']:g} s" if sc["fc_N"] else ", no external force")
        + f"; X_max = {sc['X_max_m'] * 1e3:g} mm; {sc['duration_s']:g} s simulated at dt = {sc['dt_s']:g} s "
        f"(SDIRK2), the cost sampled every {sc['sample_dt_s'] * 1e3:g} ms.",
        "",
        "Gains are read in SI units (issue 5): X = k_p e + k_i z, e in m, z in m s.",
        "",
    ]


def _result_section(doc: dict) -> list[str]:
    o, ob = doc["optimizer"], doc["objective"]
    lines = [
        "## Result",
        "",
        "| | k_p [m/m] | k_i [1/s] | objective J |",
        "|---|---:|---:|---:|",
        f"| seed (section 3.3) | 0.01 | 0.3 | {_fmt(ob['before'], digits=6)} |",
        f"| tuned ({o['method']}) | {doc['kp']:.5g} | {doc['ki']:.5g} | {_fmt(ob['after'], digits=6)} |",
        "",
    ]
    if ob["robust"]:
        r = ob["robust"]
        lines += [f"The objective is the {r['aggregate']} over {r['sets']} parameter sets drawn from the fit's "
                  f"covariance (u ~ N(u_hat, cov) in the fitted coordinates, seed {r['seed']}); on the fitted "
                  f"model alone the tuned gains score {_fmt(ob['after_nominal_model'], digits=6)}.", ""]
    if doc["ki"] < 1e-3 * max(doc["kp"], 1e-12) and not doc["scenario"]["fc_N"]:
        lines += ["The integral gain went to (numerically) zero: without a load the plant (pump flow into the "
                  "actuator) is an integrator, so a proportional law already has no steady-state error, and "
                  "any integral action only adds overshoot. Give `--fc-N` to tune against a load step.", ""]
    return lines


def _step_response_table(doc: dict) -> list[str]:
    ms, mt, b, sc = doc["metrics"]["seed"], doc["metrics"]["tuned"], doc["bound"], doc["scenario"]
    lines = [
        "## Step response",
        "",
        "| metric | seed | tuned | fastest possible |",
        "|---|---:|---:|---:|",
        f"| 10-90 % rise time [s] | {_fmt(ms['rise_time'], 's')} | {_fmt(mt['rise_time'], 's')} | {_fmt(b.get('bang_rise_time'), 's')} |",
        f"| 2 % settling time [s] | {_fmt(ms['settling_time'], 's')} | {_fmt(mt['settling_time'], 's')} | {_fmt(b.get('bang_reach_time'), 's')} |",
        f"| first entry in the 2 % band [s] | {_fmt(ms['reach_time'], 's')} | {_fmt(mt['reach_time'], 's')} | {_fmt(b.get('bang_reach_time'), 's')} |",
        f"| travel to Y_ref [s] | | | {_fmt(b['min_travel_time'], 's')} (at v_max), {_fmt(b.get('bang_travel_time'), 's')} (E = E_max from t = 0) |",
        f"| overshoot [%] | {_fmt(ms['overshoot'], digits=3)} | {_fmt(mt['overshoot'], digits=3)} | 0 |",
        f"| steady-state error [mm] | {_fmt(_mm(ms['steady_state_error']), digits=3)} | {_fmt(_mm(mt['steady_state_error']), digits=3)} | |",
        f"| peak jerk [m/s^3] | {_fmt(ms['peak_jerk'])} | {_fmt(mt['peak_jerk'])} | |",
        f"| peak X [mm] | {_fmt(_mm(ms['peak_X']))} | {_fmt(_mm(mt['peak_X']))} | {sc['X_max_m'] * 1e3:g} (X_max) |",
    ]
    if "disturbance_peak" in mt:
        lines += [
            f"| force step: peak deviation [mm] | {_fmt(_mm(ms['disturbance_peak']))} | {_fmt(_mm(mt['disturbance_peak']))} | |",
            f"| force step: 2 % recovery [s] | {_fmt(ms['recovery_time'], 's')} | {_fmt(mt['recovery_time'], 's')} | |",
        ]
    return lines + [""]


def _bound_notes(doc: dict) -> list[str]:
    """The bound paragraph, and what the peak jerk and the seed's two saturations show."""
    ms, mt, b = doc["metrics"]["seed"], doc["metrics"]["tuned"], doc["bound"]
    lines = [
        f"Bound: with the barrel held at E_max the steady delivered flow against the load pressure, divided by "
        f"S_v, gives the top speed v_max = {b['top_speed'] * 1e3:.4g} mm/s (MODEL.md section 3; `tuning.top_speed`), "
        f"so no controller travels the step in less than |DY|/v_max = {b['min_travel_time']:.4g} s. The last "
        "column is the simulated fastest travel, the barrel on its end stop from t = 0 (open loop, "
        "`tuning.bang_response`): a closed loop starting from E = 0 cannot enter the 2 % band sooner. Its rise "
        "time is a reference rather than a bound: any response saturated between 10 % and 90 % travels at the "
        "same top speed (the stop's compliance lets E exceed E_max by 0.29 %, and the start transient's "
        "compressed oil adds ~0.1 %), so it matches it to a few tenths of a percent."
        + (" Settling is measured up to the force step." if doc["scenario"]["fc_N"] else ""),
        "",
    ]
    if ms.get("peak_jerk") and mt.get("peak_jerk"):
        ratio = mt["peak_jerk"] / ms["peak_jerk"]
        lines += [
            f"Peak jerk: the tuned gains' is {ratio:.2g} times the seed's. It is the start of the travel: the "
            "valve opens at once, E reaches its stop within ~2 ms and the payload's acceleration rings at the "
            "hydraulic resonance; only a slower start (a smaller k_p e(0)) lowers it. Raise `--weights jerk=...` "
            "to trade settling time for smoothness.",
            "",
        ]
    base = doc["baselines"]
    s1, s15 = base.get("seed_xmax_1mm"), base.get("seed_xmax_1.5mm")
    if s1 and s15 and s1["objective"] == s15["objective"]:
        lines += [
            f"With the seed's gains the command peaks at {ms['peak_X'] * 1e3:.2g} mm, below both saturations, so "
            "X_max = 1 mm and 1.5 mm give the same response: under the SI reading of the gains (issue 5) this "
            "model does not show the seed's difference between its Figs. 7 and 8 (about 400 ms against 100 ms).",
            "",
        ]
    return lines


def _baselines_section(doc: dict) -> list[str]:
    o, ob, sc = doc["optimizer"], doc["objective"], doc["scenario"]
    lines = [
        "## Baselines",
        "",
        "| method | k_p [m/m] | k_i [1/s] | X_max [mm] | objective J | simulations |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for k, v in doc["baselines"].items():
        xm = v.get("X_max", sc["X_max_m"]) * 1e3
        lines.append(f"| {k} | {v['kp']:.5g} | {v['ki']:.5g} | {xm:g} | {_fmt(v['objective'], digits=8)} | {v['simulations']} |")
    lines.append(f"| gradient ({o['method']}, forward mode) | {doc['kp']:.5g} | {doc['ki']:.5g} | {sc['X_max_m'] * 1e3:g} "
                 f"| {_fmt(ob['after'], digits=8)} | {o['simulations']} |")
    lines += [
        "",
        f"Gradient tuning: {o['iterations']} iterations, {o['simulations']} simulations (each with its two "
        f"forward-mode tangents, which cost about as much as a forward run), {o['wall_time_s']:g} s including compilation; "
        f"stopped on: {o['reason']}. The baselines' simulations are forward runs without gradients. The seed "
        "rows with another X_max are scored with the same weights and normalisations.",
        "",
    ]
    return lines


def _robust_section(doc: dict) -> list[str]:
    if "robust" not in doc:
        return []
    r = doc["robust"]
    lines = ["## Robustness over the drawn parameter sets", "",
             "| gains | mean J | worst J | worst settling [s] | worst overshoot [%] |", "|---|---:|---:|---:|---:|"]
    for k in ("seed", "tuned"):
        lines.append(f"| {k} | {_fmt(r[k]['objective_mean'])} | {_fmt(r[k]['objective_max'])} | "
                     f"{_fmt(r[k]['settling_time_max'], 's')} | {_fmt(r[k]['overshoot_max'])} |")
    return lines + [""]


def _plots_section(plots: list[str]) -> list[str]:
    lines = ["## Plots", ""]
    for p in plots:
        lines += [f"![{p}]({p})", "", PLOT_CAPTIONS.get(p, ""), ""]
    return lines


def render_report(doc: dict, plots: list[str]) -> str:
    """The markdown report of a tuning run (numbers from ``doc``, the gains.json document;
    ``plots``: the plots' file names, in order)."""
    return "\n".join(_header_section(doc) + _result_section(doc) + _step_response_table(doc) + _bound_notes(doc)
                     + _baselines_section(doc) + _robust_section(doc) + _plots_section(plots))


# --------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------
def make_plots(run: TuningRun, out_dir: str | Path) -> list[str]:
    """Write the run's PNG plots into ``out_dir``; returns their paths, in report order.

    Always the step responses and the cost history; the landscape with a grid search,
    the disturbance rejection with a force step, the spread with a parameter batch.
    """
    out = Path(out_dir)
    runs = [("seed", run.seeds["seed"].trajectory, float(run.params.X_max))]
    if "seed_xmax_1.5mm" in run.seeds:
        runs.append(("seed_xmax_1.5mm", run.seeds["seed_xmax_1.5mm"].trajectory, 1.5e-3))
    runs.append(("tuned", run.tuned.trajectory, float(run.params.X_max)))
    res = run.result
    plots = [plot_step_responses(out / "step_response.png", run.scenario, run.bounds, runs, params=run.params,
                                 kp=res.kp, ki=res.ki),
             plot_cost_history(out / "cost_history.png", res, run.baseline, n_sets=run.n_sets)]
    if run.baseline is not None and run.baseline.grid is not None:
        plots.append(plot_landscape(out / "landscape.png", run.baseline, res))
    if run.scenario.force:
        plots.append(plot_disturbance(out / "disturbance.png", run.scenario, run.tuned.trajectory, kp=res.kp,
                                      ki=res.ki, S_v=float(run.params.S_v)))
    if run.robust is not None:
        plots.append(plot_robust(out / "robust.png", run.robust, run.scenario))
    return plots


def write_outputs(run: TuningRun, out_dir: str | Path) -> tuple[dict, list[str]]:
    """Write gains.json, the plots and report.md into ``out_dir`` (which must exist).

    Returns the gains.json document and the plots' paths.
    """
    out = Path(out_dir)
    doc = gains_document(run)
    write_json_atomic(out / "gains.json", doc)
    plots = make_plots(run, out)
    write_text_atomic(out / "report.md", render_report(doc, [Path(p).name for p in plots]))
    return doc, plots
