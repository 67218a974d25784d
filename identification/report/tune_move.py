"""The files of a move tuning (``ieha tune --reference minjerk|scurve``, ``--jerk-max``,
``--pareto``): gains.json with its ``front`` list, one reference CSV and one parameter
file per tuned point, report.md, the plots, and the table the command prints.

A point's reference CSV (``time_s, yref_mm, fc_N, speed_rpm``, 10 kHz or finer, piecewise
linear: its slope is the feedforward's dY_ref/dt) is a closed-loop trace of MODEL.md
section 5: ``ieha simulate POINT.csv --params POINT_params.json`` (or ``--params
gains.json``, which picks the point whose reference it is) replays it with k_ff.
Nothing here simulates; `identification.cli.tune_move` computes the `MoveRun`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from ..data.params_io import write_json_atomic, write_text_atomic
from ..tuning.reference import shape_dict
from .common import json_number, md_table

CSV_DT = 1e-4
"""Largest sample interval of a reference CSV [s] (10 kHz)."""


@dataclasses.dataclass(frozen=True)
class MoveRun:
    """What a move tuning computed (`identification.cli.tune_move`)."""

    model: str
    params: Any
    """The nominal model with the run's X_max."""
    problem: Any
    """The `MoveProblem` (scenario, kind, the main point's jerk limit, weights)."""
    bounds: dict[str, float]
    main: Any
    """The `MovePoint` whose gains are gains.json's top-level ones."""
    front: list
    """The `MovePoint` of each jerk limit (``--pareto``), else []."""
    baselines: list
    """`MoveBaseline` (Nelder-Mead) at the same jerk limits, or []."""
    seed: Any
    """The seed's gains on the step: (metrics, trajectory)."""
    step_tuned: Any
    """Today's step tuning: (k_p, k_i, metrics, trajectory, simulations)."""
    reach_bounds: dict[float, float]
    """jerk limit -> `reach_time_bound` [s]."""
    n_sets: int = 1
    robust_aggregate: str = "mean"


# --------------------------------------------------------------------------------------
# files of a point
# --------------------------------------------------------------------------------------
def reference_csv_text(t, y_ref, F_c, omega_rpm: float) -> str:
    """``time_s,yref_mm,fc_N,speed_rpm`` at the samples, refined to <= `CSV_DT` by
    linear interpolation (the same piecewise-linear function, so the same slopes)."""
    t, y_ref, F_c = (np.asarray(a, float) for a in (t, y_ref, F_c))
    h = float(np.max(np.diff(t)))
    k = max(1, int(np.ceil(h / CSV_DT - 1e-9)))
    if k > 1:
        tf = np.linspace(t[0], t[-1], (t.size - 1) * k + 1)
        y_ref, F_c, t = np.interp(tf, t, y_ref), np.interp(tf, t, F_c), tf
    lines = ["time_s,yref_mm,fc_N,speed_rpm"]
    lines += [f"{a:.7f},{b * 1e3:.12g},{c:.10g},{omega_rpm:.10g}" for a, b, c in zip(t, y_ref, F_c)]
    return "\n".join(lines) + "\n"


def point_params(params, point) -> dict[str, float]:
    """The full parameter set of a point (plain overrides for ``ieha simulate --params``)."""
    out = {k: float(np.asarray(v)) for k, v in params.as_dict().items()}
    out.update(k_p=point.k_p, k_i=point.k_i, k_ff=point.k_ff)
    return out


def point_entry(point, csv_name: str, reach_bound: float | None) -> dict[str, Any]:
    """One entry of gains.json's ``front`` (the issue's fields, then the details)."""
    m = point.metrics
    return {
        "k_p": point.k_p, "k_i": point.k_i, "k_ff": point.k_ff,
        "reference": shape_dict(point.kind, point.shape),
        "reference_csv": csv_name,
        "settling_time_s": json_number(m.get("settling_time")),
        "peak_jerk_m_s3": json_number(m.get("peak_jerk")),
        "overshoot_pct": json_number(m.get("overshoot")),
        "jerk_limit_m_s3": point.jerk_limit,
        "jerk_limited_bound_s": json_number(reach_bound),
        "params_json": csv_name.replace(".csv", "_params.json"),
        "objective": json_number(point.result.cost_after),
        "simulations": point.result.simulations,
        "iterations": len(point.result.history) - 1,
        "reason": point.result.reason,
        "wall_time_s": round(point.wall_s, 1),
        "metrics": {k: json_number(v) for k, v in m.items()},
    }


def write_point_files(out: Path, name: str, run: MoveRun, point) -> str:
    """``name``.csv and ``name``_params.json under ``out``; returns the CSV's path relative to out."""
    sc = run.problem.scenario
    tr = point.trajectory
    omega_rpm = float(run.params.omega) * 60.0 / (2.0 * np.pi)
    write_text_atomic(out / f"{name}.csv", reference_csv_text(np.asarray(tr.t), np.asarray(tr.inputs.Y_ref),
                                                               sc.force_samples(), omega_rpm))
    write_json_atomic(out / f"{name}_params.json", point_params(run.params, point))
    return f"{name}.csv"


# --------------------------------------------------------------------------------------
# gains.json
# --------------------------------------------------------------------------------------
def _baseline_entry(b) -> dict[str, Any]:
    return {"method": "nelder-mead", "jerk_limit_m_s3": b.jerk_limit, "objective": json_number(b.cost),
            "simulations": b.simulations, "wall_time_s": round(b.wall_s, 1),
            "settling_time_s": json_number(b.metrics.get("settling_time")),
            "peak_jerk_m_s3": json_number(b.metrics.get("peak_jerk")),
            "overshoot_pct": json_number(b.metrics.get("overshoot"))}


def move_document(run: MoveRun, main_csv: str, front_csvs: list[str]) -> dict:
    """gains.json of a move tuning: the main point's gains and reference at the top (as a
    step tuning's ``kp``/``ki``), the ``front``, the baselines and the bounds."""
    main, sc, pr = run.main, run.problem.scenario, run.problem
    seed_m, _ = run.seed
    kp_s, ki_s, step_m, _, step_sims = run.step_tuned
    doc = point_entry(main, main_csv, run.reach_bounds.get(main.jerk_limit))
    doc = {"kp": main.k_p, "ki": main.k_i, **doc}
    doc.update({
        "units": {"kp": "m/m", "ki": "1/s", "k_ff": "s (m of spool per m/s of dY_ref/dt)",
                  "settling_time_s": "s (2 % band of the move)", "peak_jerk_m_s3": "m/s^3", "overshoot_pct": "%"},
        "jerk_max_m_s3": pr.jerk_max,
        "objective_definition": "identification/tuning/motion.py docstring",
        "weights": pr.weights.as_dict(), "peak_weight": pr.peak_weight,
        "robust": None if run.n_sets == 1 else {"sets": run.n_sets, "aggregate": run.robust_aggregate},
        "bound": {k: json_number(v) for k, v in run.bounds.items()},
        "comparison": {
            "seed": {"kp": 0.01, "ki": 0.3, "reference": {"kind": "step"},
                     "metrics": {k: json_number(v) for k, v in seed_m.items()}},
            "step_tuned": {"kp": kp_s, "ki": ki_s, "reference": {"kind": "step"}, "simulations": step_sims,
                           "metrics": {k: json_number(v) for k, v in step_m.items()}},
        },
        "scenario": {"move_m": sc.y_step, "duration_s": sc.duration, "fc_N": sc.force,
                     "fc_time_s": sc.t_force if sc.force else None, "fc_ramp_s": sc.force_ramp,
                     "X_max_m": float(run.params.X_max), "dt_s": sc.dt, "sample_dt_s": sc.sample_dt,
                     "reference": pr.kind},
        "model": run.model,
    })
    if run.front:
        doc["front"] = [point_entry(p, c, run.reach_bounds.get(p.jerk_limit)) for p, c in zip(run.front, front_csvs)]
    if run.baselines:
        doc["baselines"] = [_baseline_entry(b) for b in run.baselines]
    return doc


# --------------------------------------------------------------------------------------
# the table on stdout and report.md
# --------------------------------------------------------------------------------------
def _ms(x):
    return "not settled" if x is None else f"{x * 1e3:.1f}"


def front_table(doc: dict) -> str:
    """Gradient tuning against Nelder-Mead at each jerk limit (markdown)."""
    b_min = doc["bound"].get("bang_reach_time")
    points = doc.get("front") or [doc]
    bases = {b["jerk_limit_m_s3"]: b for b in doc.get("baselines", [])}
    rows = []
    for p in points:
        J = p["jerk_limit_m_s3"]
        ts = p["settling_time_s"]
        ratio = "" if (ts is None or not b_min) else f"{ts / b_min:.2f}"
        row = ["-" if J is None else f"{J:.0f}", _ms(ts), ratio, f"{p['peak_jerk_m_s3']:.0f}",
               f"{p['overshoot_pct']:.2f}", f"{p['objective']:.5g}", str(p["simulations"])]
        b = bases.get(J)
        row += (["-", "-", "-"] if b is None else
                [f"{b['objective']:.5g}", str(b["simulations"]), _ms(b["settling_time_s"])])
        rows.append(row)
    head = ["jerk limit [m/s^3]", "settling [ms]", "x bound", "peak jerk [m/s^3]", "overshoot [%]",
            "J gradient", "sims gradient", "J Nelder-Mead", "sims Nelder-Mead", "settling NM [ms]"]
    return md_table(head, rows)


def render_move_report(doc: dict, plots: list[str]) -> str:
    sc, b = doc["scenario"], doc["bound"]
    lines = [f"# Move tuning: {sc['move_m'] * 1e3:g} mm, reference {sc['reference']}", "",
             f"Model: {doc['model']}; X_max = {sc['X_max_m'] * 1e3:g} mm; F_c = {sc['fc_N']:g} N"
             + (f" from {sc['fc_time_s']:g} s (ramp {sc['fc_ramp_s']:g} s)" if sc["fc_N"] else "")
             + f"; {sc['duration_s']:g} s at dt = {sc['dt_s']:g} s.", "",
             f"Minimum-time bound (bang-bang travel to 98 %): {_ms(b.get('bang_reach_time'))} ms.", "",
             "## Tuned points", "", front_table(doc), ""]
    comp = doc["comparison"]
    lines += ["## For comparison (step reference)", "",
              md_table(["gains", "k_p", "k_i", "settling [ms]", "peak jerk [m/s^3]", "overshoot [%]"],
                       [[name, f"{c['kp']:.4g}", f"{c['ki']:.3g}", _ms(c["metrics"].get("settling_time")),
                         f"{c['metrics'].get('peak_jerk', 0):.0f}", f"{c['metrics'].get('overshoot', 0):.2f}"]
                        for name, c in (("seed", comp["seed"]), ("step-tuned", comp["step_tuned"]))]), ""]
    lines += ["## Plots", ""] + [f"![{p}]({p})" for p in plots] + [""]
    return "\n".join(lines)


def write_move_outputs(run: MoveRun, out_dir: str | Path) -> tuple[dict, list[str]]:
    """gains.json, the reference CSVs and parameter files, the plots and report.md."""
    from .tune_move_plots import plot_front, plot_move_responses

    out = Path(out_dir)
    main_csv = write_point_files(out, "reference", run, run.main)
    front_csvs = [write_point_files(out, f"front/point_{i:02d}", run, p) for i, p in enumerate(run.front)]
    doc = move_document(run, main_csv, front_csvs)
    write_json_atomic(out / "gains.json", doc)
    plots = [plot_move_responses(run, out / "move_response.png")]
    if run.front:
        plots.append(plot_front(run, doc, out / "front.png"))
    names = [Path(p).name for p in plots]
    write_text_atomic(out / "report.md", render_move_report(doc, names))
    return doc, [str(p) for p in plots]


__all__ = ["CSV_DT", "MoveRun", "front_table", "move_document", "point_entry", "point_params",
           "reference_csv_text", "render_move_report", "write_move_outputs"]
