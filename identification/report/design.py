"""What ``ieha design`` writes: design.csv, design.json, report.md and plots (issue 16).

* ``design.csv``: the input columns of a transient trace (MODEL.md section 5:
  ``time_s,x_mm,fc_N,speed_rpm``) at 10 kHz, run from rest;
* ``design.json``: predicted standard errors (SI and relative) of the design and of each
  reference excitation at its best setting, the criterion's history, the limits, the
  noise levels, the robustness over draws from the prior's covariance;
* ``report.md`` with the plots: the designed signals and their spectra, the predicted
  error bars against the references, the criterion's history.
"""

from __future__ import annotations

import datetime
from pathlib import Path

import numpy as np

from ..fit.objective import sigma_to_file_units
from ..data.params_io import write_bytes_atomic, write_json_atomic, write_text_atomic
from ..data.synthetic import write_csv
from .common import Plot, fmt, json_safe, md_table, new_figure, png_bytes, style_axes

FORMAT = "ieha-design/1"


def design_columns(study) -> dict[str, np.ndarray]:
    """The bench's input columns of the designed test (file units)."""
    t = study.limits.times()
    rpm = study.limits.omega * 60.0 / (2.0 * np.pi)
    # the handed-back test: the descent's result, or the candidate that beat it (issue 39)
    x, fc = getattr(study, "x", study.design.x), getattr(study, "fc", study.design.fc)
    return {"time_s": t, "x_mm": np.asarray(x) * 1e3, "fc_N": np.asarray(fc),
            "speed_rpm": np.full_like(t, rpm)}


def design_document(study, *, command=None, with_files=(), sigma_source=None) -> dict:
    """The design.json document."""
    p, d = study.problem, study.design
    refs = {fam: {"setting": r.reference.setting, "label": r.reference.label,
                  "criterion": r.prediction.criterion, "predicted_stderr": r.prediction.stderr,
                  "predicted_rel_stderr": r.prediction.rel_stderr,
                  "peak_abs_e_mm": 1e3 * r.prediction.e_peak, "eccentricity_penalty": r.prediction.penalty,
                  "score": r.prediction.score,
                  "limit_check": None if getattr(r, "limit", None) is None else r.limit.as_dict(),
                  "sweep": [{"setting": s, "criterion": c} for s, c in r.sweep]}
            for fam, r in study.references.items()}
    doc = {
        "format": FORMAT,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": list(command) if command is not None else None,
        "criterion": p.criterion,
        "criterion_definition": {"D": "log det C / n_targets", "A": "log trace C",
                                 "E": "log lambda_max(C)"}[p.criterion]
        + ", C the relative covariance of the targeted parameters (to be minimised)",
        "free": list(p.free),
        "target": list(p.target),
        "channels": list(p.channels),
        "sigma": sigma_to_file_units(p.sigma),
        "sigma_source": sigma_source or {},
        "with": [str(f) for f in with_files],
        "limits": {**study.limits.as_dict(),
                   "e_max_mm": None if p.e_max is None else 1e3 * p.e_max},
        "peak_abs_e_mm": 1e3 * study.prediction.e_peak,
        "eccentricity_penalty": study.prediction.penalty,
        "predicted_score": study.prediction.score,
        "score_definition": "the criterion plus the eccentricity penalty (0 without a limit on |E|): what the "
                            "descent minimises and the references are ranked on",
        "end_stops_mm": 1e3 * float(p.prior.E_max),
        "prior": {n: float(getattr(p.prior, n)) for n in p.free},
        "predicted_criterion": study.prediction.criterion,
        "predicted_stderr": study.prediction.stderr,
        "predicted_rel_stderr": study.prediction.rel_stderr,
        "references": refs,
        "predicted_rel_stderr_over_phase": _over_phases(study),
        "fit_dt_s": getattr(study, "dt", None),
        "criterion_history": {"best_start": d.best_start,
                              "starts": [list(s.history) for s in d.starts],
                              "start_origins": [s.origin for s in d.starts]},
        "timings": {"compile_s": d.compile_s, "optimise_s": d.optimise_s},
    }
    chosen = getattr(study, "chosen", None)
    if chosen is not None:
        doc["handed_back"] = {**(study.gain or {}),
                              "limit_check": None if chosen.limit is None else chosen.limit.as_dict(),
                              "description": "the test in design.csv: the candidate (the descent's result, its "
                                             "screened start, each family's best reference), held to the limit on "
                                             "|E| over the judged shaft angles, of lowest mean score over the "
                                             "prior and the descent's draws"}
        doc["candidates"] = [c.as_dict() for c in study.candidates]
    if study.robustness is not None:
        rob = study.robustness
        doc["robustness"] = {
            "n_draws": rob.n_draws,
            "description": "criterion and largest relative stderr at parameter sets drawn from the prior's "
                           "covariance (the same draws for every test)",
            "tests": {k: {"criterion": v, "worst_rel_stderr": rob.worst_rel_stderr[k],
                          "criterion_mean": float(np.mean(v)), "criterion_max": float(np.max(v))}
                      for k, v in rob.criterion.items()}}
    return json_safe(doc)


def _over_phases(study) -> dict | None:
    """The design's predicted relative standard errors over the shaft angle at the first
    sample (min, median, max over `DesignStudy.over_phases`)."""
    preds = getattr(study, "over_phases", ())
    if not preds:
        return None
    out = {"n_angles": len(preds),
           "description": "the design's predicted relative standard errors with the test run at shaft angles "
                          "spread over the turn (the bench does not choose it): a fit realises one of them"}
    for n in study.problem.free:
        v = np.array([p.rel_stderr[n] for p in preds])
        out[n] = {"min": float(v.min()), "median": float(np.median(v)), "max": float(v.max())}
    # Where the test touches the stops depends on the angle too: angle 0 alone can miss it.
    peaks = 1e3 * np.array([p.e_peak for p in preds])
    out["peak_abs_e_mm"] = {"min": float(peaks.min()), "median": float(np.median(peaks)), "max": float(peaks.max())}
    return out


def _signals_plot(study) -> Plot:
    t = study.limits.times()
    fig = new_figure(9, 6)
    axes = fig.subplots(2, 2)
    rate = 1.0 / (t[1] - t[0])
    for row, (name, v, lim, unit) in enumerate((
            ("X", np.asarray(getattr(study, "x", study.design.x)) * 1e3, study.limits.x_max * 1e3, "mm"),
            ("F_c", np.asarray(getattr(study, "fc", study.design.fc)), study.limits.fc_max, "N"))):
        ax = axes[row, 0]
        ax.plot(t * 1e3, v, lw=0.8)
        for s in (-1, 1):
            ax.axhline(s * lim, color="k", ls=":", lw=0.8)
        ax.set_xlabel("time [ms]")
        ax.set_ylabel(f"{name} [{unit}]")
        style_axes(ax)
        ax = axes[row, 1]
        f = np.fft.rfftfreq(len(v), 1.0 / rate)
        a = np.abs(np.fft.rfft(v - np.mean(v))) / len(v)
        ax.semilogy(f, np.maximum(a, 1e-12 * max(a.max(), 1e-30)), lw=0.8)
        ax.axvline(study.limits.bandwidth, color="r", ls="--", lw=0.8)
        ax.set_xlim(0, min(rate / 2, 4 * study.limits.bandwidth))
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel(f"|{name}| spectrum [{unit}]")
        style_axes(ax)
    cap = ("The designed X(t) and F_c(t) with their limits (dotted), and their amplitude spectra with the "
           "valve drive's bandwidth (dashed).")
    return Plot("design_signals.png", "Designed signals and their spectra", cap, None, png_bytes(fig))


def _error_bar_plot(study) -> Plot:
    names = list(study.problem.free)
    tests = {"design": study.prediction.rel_stderr}
    tests.update({r.reference.label: r.prediction.rel_stderr for r in study.references.values()})
    fig = new_figure(9, 4)
    ax = fig.subplots()
    width = 0.8 / len(tests)
    for k, (label, rel) in enumerate(tests.items()):
        ax.bar(np.arange(len(names)) + (k - (len(tests) - 1) / 2) * width, [100 * rel[n] for n in names],
               width, label=label)
    ax.set_yscale("log")
    ax.set_xticks(np.arange(len(names)), names)
    ax.set_ylabel("predicted rel. standard error [%]")
    ax.legend(fontsize=7)
    style_axes(ax)
    cap = "Predicted relative standard errors (with the --with files) of the design and of each reference."
    return Plot("design_error_bars.png", "Predicted error bars against the references", cap, None, png_bytes(fig))


def _history_plot(study) -> Plot:
    fig = new_figure(7, 3.5)
    ax = fig.subplots()
    for s in study.design.starts:
        ax.plot(s.history, lw=1.2 if s.index == study.design.best_start else 0.7, label=f"start {s.index + 1}")
    for r in study.references.values():
        ax.axhline(r.prediction.score, ls=":", lw=0.8, color="gray")
    ax.axhline(study.prediction.score, ls="--", lw=0.8, color="k", label="design, at the prior")
    ax.set_xlabel("iteration")
    ax.set_ylabel(f"score (criterion {study.problem.criterion} + |E| penalty)")
    ax.legend(fontsize=7)
    style_axes(ax)
    k = getattr(study, "descent_draws", 0)
    over = (f"the mean over the prior and {k} parameter sets drawn from its covariance, each at its own shaft "
            f"angle" if k else "at the prior")
    cap = (f"The score (the criterion plus the penalty on |E| beyond its limit) during the descent, each start: "
           f"{over}. Dashed: the design's score at the prior, shaft angle 0; dotted: the references' best "
           f"settings, likewise at the prior and angle 0.")
    return Plot("design_history.png", "Criterion history", cap, None, png_bytes(fig))


def _depth_um(excess_mm: float) -> str:
    """A depth past a bound in um, with a decimal below 1 um (not '0 um into them')."""
    um = 1e3 * excess_mm
    return f"{um:.0f}" if um >= 1.0 else f"{um:.1f}"


def bound_passed(peak: float, stops: float, limit: float | None) -> tuple[str, float] | None:
    """Which bound a peak |E| passed, and by how much (all three in one unit): ``("stops",
    peak - stops)``, else ``("limit", peak - limit)`` where a limit is set (None or 0: no
    limit; the handed-back test is held within it over the judged angles at the prior, so
    this is for what is not: another angle, or no limit), else None. The report's sentences and
    ``ieha design``'s table judge by this one rule."""
    if peak > stops:
        return "stops", peak - stops
    if limit and peak > limit:
        return "limit", peak - limit
    return None


def _peak_warning(doc: dict, peak: float | None = None) -> str:
    """What the design's peak |E| [mm] (default: at the prior, angle 0) passed: the end stops,
    or the limit; empty when it passed neither."""
    stops, limit = doc["end_stops_mm"], doc["limits"].get("e_max_mm")
    passed = bound_passed(doc["peak_abs_e_mm"] if peak is None else peak, stops, limit)
    if passed is None:
        return ""
    if passed[0] == "stops":
        return (f": **the test reaches the end stops**, {_depth_um(passed[1])} um into them, so the fit "
                f"needs the step above and part of its information comes from the stops' model")
    return f": past the limit of {limit:g} mm, short of the stops"


def _angles_warning(doc: dict, peak: float) -> str:
    """`_peak_warning`'s verdict on the largest peak |E| [mm] over the shaft angles, short."""
    stops, limit = doc["end_stops_mm"], doc["limits"].get("e_max_mm")
    passed = bound_passed(peak, stops, limit)
    if passed is None:
        return ""
    if passed[0] == "stops":
        return f" (**up to {_depth_um(passed[1])} um into the end stops** at some angles)"
    return f" (past the limit of {limit:g} mm at some angles, short of the stops)"


def _handed_back_lines(doc: dict) -> list[str]:
    """The winner, the gain in words and every candidate's peak |E| over the judged angles."""
    hb = doc.get("handed_back")
    if not hb:
        return []
    lines = ["", "## The test handed back", "", hb["sentence"]]
    check = hb.get("limit_check")
    if check:
        lines[-1] += (f" Its peak |E| over {check['n_angles']} shaft angles at the prior (and "
                      f"{check.get('n_refined', 0)} between its largest peaks): "
                      f"{check['peak_abs_e_mm']:.4f} mm, within the limit of {check['limit_mm']:g} mm less a margin "
                      f"of {1e3 * check['margin_mm']:.1f} um for the peaks between the angles"
                      if check["within"] else
                      f" **No candidate keeps the limit**: its peak |E| over {check['n_angles']} shaft angles at "
                      f"the prior is {check['peak_abs_e_mm']:.4f} mm against {check['limit_mm']:g} mm.")
        lines[-1] += "." if check["within"] else ""
    rows = []
    for c in doc.get("candidates", []):
        lim = c.get("limit") or {}
        rows.append([c["label"] + (" **(handed back)**" if c["label"] == hb.get("winner") else ""),
                     fmt(c["x_level"], 3), fmt(lim.get("peak_abs_e_mm"), 4), fmt(c["mean_score"], 4),
                     fmt(100 * c["mean_largest_rel_stderr"], 3), "yes" if c["admissible"] else "no"])
    lines += ["", md_table(["candidate", "X level", "peak abs(E) over the angles [mm]", f"mean score ({hb['over']})",
                            "mean largest rel. stderr [%]", "keeps the limit"], rows)]
    return lines


def report_markdown(doc: dict, plots) -> str:
    names = doc["free"]
    refs = doc["references"]
    lines = ["# Experiment design (`ieha design`)", ""]
    lim = doc["limits"]
    # The limit on |E| steers the descent by a penalty and binds the handed-back test over the judged angles.
    e_limit = f", |E| limited to {lim['e_max_mm']:g} mm" if lim.get("e_max_mm") else ""
    lines.append(f"Test of {lim['duration_s']:g} s at {lim['speed_rpm']:g} rpm, |X| <= {lim['x_max_mm']:g} mm, "
                 f"|F_c| <= {lim['fc_max_N']:g} N{e_limit}, bandwidth {lim['bandwidth_hz']:g} Hz; channels "
                 f"{', '.join(doc['channels'])}; criterion {doc['criterion']} ({doc['criterion_definition']}); "
                 f"targets {', '.join(doc['target'])}; with {', '.join(doc['with']) or 'no other files'}.")
    if doc.get("fit_dt_s"):
        lines += ["", f"Predicted at the simulation step {doc['fit_dt_s']:g} s: fit this test's data at that step "
                      f"or a finer one (`ieha fit --design design.json` takes it, or `ieha fit --dt "
                      f"{doc['fit_dt_s']:g}`)."]
    if doc.get("peak_abs_e_mm") is not None and doc.get("end_stops_mm"):
        lines += ["", f"The barrel's largest |E| along the designed test, at the prior: {doc['peak_abs_e_mm']:.3f} mm "
                      f"(end stops at {doc['end_stops_mm']:g} mm){_peak_warning(doc)}."]
        over = (doc.get("predicted_rel_stderr_over_phase") or {}).get("peak_abs_e_mm")
        if over and over["min"] is not None and over["max"] is not None:
            lines[-1] += (f" Over the shaft angle at the first sample: {over['min']:.3f} .. {over['max']:.3f} mm"
                          f"{_angles_warning(doc, over['max'])}.")
    lines += _handed_back_lines(doc)
    lines += ["", "## Predicted relative standard errors [%]", ""]
    header = ["parameter", "handed back" if doc.get("handed_back") else "design"] + [refs[r]["label"] for r in refs]
    rows = [[n, fmt(100 * doc["predicted_rel_stderr"][n], 3)]
            + [fmt(100 * refs[r]["predicted_rel_stderr"][n], 3) for r in refs] for n in names]
    rows.append(["criterion", fmt(doc["predicted_criterion"], 4)] + [fmt(refs[r]["criterion"], 4) for r in refs])
    if doc.get("peak_abs_e_mm") is not None:
        rows.append(["largest abs(E) [mm]", fmt(doc["peak_abs_e_mm"], 3)]
                    + [fmt(refs[r].get("peak_abs_e_mm"), 3) for r in refs])
    lines += [md_table(header, rows), ""]
    phases = doc.get("predicted_rel_stderr_over_phase")
    if phases:
        lines += [f"## The design's predicted relative standard errors over the shaft angle [%] "
                  f"({phases['n_angles']} angles over the turn)", "",
                  "The bench does not choose the angle of the shaft at the first sample; a fit realises the "
                  "error bars of its own angle.", ""]
        lines.append(md_table(["parameter", "min", "median", "max"],
                              [[n, fmt(100 * phases[n]["min"], 3), fmt(100 * phases[n]["median"], 3),
                                fmt(100 * phases[n]["max"], 3)] for n in names]))
        lines.append("")
    if "robustness" in doc:
        rob = doc["robustness"]
        lines += [f"## Robustness ({rob['n_draws']} draws from the prior's covariance)", ""]
        lines.append(md_table(["test", "criterion mean", "criterion max", "largest rel. stderr max [%]"], [
            [k, fmt(v["criterion_mean"]), fmt(v["criterion_max"]), fmt(100 * max(v["worst_rel_stderr"]), 3)]
            for k, v in rob["tests"].items()]))
        lines.append("")
    for p in plots:
        lines += [f"## {p.title}", "", f"![{p.title}]({p.filename})", "", p.caption, ""]
    return "\n".join(lines)


def write_design(out: Path, study, *, command=None, with_files=(), sigma_source=None) -> list[str]:
    """Write design.csv, design.json, report.md and the plots into ``out``; returns the file names."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "design.csv", design_columns(study), overwrite=True,
              comment=f"designed by ieha design (criterion {study.problem.criterion}); run from rest")
    doc = design_document(study, command=command, with_files=with_files, sigma_source=sigma_source)
    write_json_atomic(out / "design.json", doc)
    plots = [_signals_plot(study), _error_bar_plot(study), _history_plot(study)]
    for p in plots:
        write_bytes_atomic(out / p.filename, p.png)
    write_text_atomic(out / "report.md", report_markdown(doc, plots))
    return ["design.csv", "design.json", "report.md"] + [p.filename for p in plots]
