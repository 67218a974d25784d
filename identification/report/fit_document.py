"""A fit's ``params.json`` document (issue 3, item 5), and the per-file view of a fit
(measured, fitted, residual) that the plots and the markdown report read.

`params_document` builds the document from a `identification.fit.FitResult`: every
parameter of `ieha_jax.PARAM_NAMES` (value SI, standard error, 95 % interval, unit, free
or fixed), the correlation and covariance of the free ones (the covariance in the format
of `identification.fit.transforms`, read by ``ieha tune --robust``), the noise levels in file
units (MODEL.md section 5), the cost, convergence, datasets, identifiability and timings.
Non-finite numbers (an undetermined parameter's infinite error) are written as null.
"""

from __future__ import annotations

import dataclasses
import datetime
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ieha_jax import param_info

from ..data.csv_files import CHANNEL_UNIT_LABELS, CHANNEL_UNITS, CHANNELS
from ..data.gaps import present
from ..uncertainty.diagnostics import Diagnostics, file_name, fit_diagnostics
from ..uncertainty.sensitivity import (GROWTH_LIMIT, MIN_TURNS, STEP_GROWTH, chaos_warnings, chaotic_traces,
                                      sensitivity_growth)
from ..fit.objective import sigma_to_file_units
from ..fit.residual_model import DOWN_WEIGHTED
from .common import json_number, json_safe, slug

FORMAT = "ieha-fit/1"
"""The ``"format"`` entry of params.json."""

CHANNEL_NAMES = {"flow_lpm": "delivered flow Q", "y_mm": "payload position Y",
                 "p_bar": "load pressure P_v", "e_mm": "barrel eccentricity E"}
"""What each measured channel is, for titles and tables (MODEL.md section 5)."""


def best_start_index(result) -> int:
    """Index of the start with the lowest finite cost (0 when none is finite): the start the
    fit kept."""
    finite = [i for i, s in enumerate(result.starts) if math.isfinite(s.cost) and s.status != "nan"]
    if not finite:
        return 0
    return min(finite, key=lambda i: result.starts[i].cost)


@dataclasses.dataclass(frozen=True)
class DatasetFit:
    """One file's measured and fitted channels (SI) and its residual statistics."""

    index: int
    path: str
    name: str
    """Short name for titles (file name)."""
    slug: str
    """Unique file-name-safe stem for plot files."""
    kind: str
    rows: int
    dataset: Any
    measured: dict[str, np.ndarray]
    """Each channel's samples present (SI; a channel with missing samples has fewer than
    ``rows``, at the rows ``present`` marks)."""
    fitted: dict[str, np.ndarray]
    """The fitted model as the sensor reads it: the prediction plus the channel's fitted offset,
    at the samples present."""
    residual: dict[str, np.ndarray]
    """fitted - measured (SI), the offset removed, at the samples present."""
    offsets: dict[str, float] = dataclasses.field(default_factory=dict)
    """The fitted sensor offset of each channel given ``--offsets`` [file units]."""
    weights: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    """The robust loss's final weight of each sample per channel (empty for l2)."""
    present: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    """Per channel, which of the file's rows have a sample (issue 38: a missing one has no
    residual); the plots draw the channel at those rows (`at_samples`)."""

    def at_samples(self, channel: str, x: np.ndarray) -> np.ndarray:
        """``x`` (one value per row of the file: its times) at the channel's samples present."""
        mask = self.present.get(channel)
        return np.asarray(x) if mask is None else np.asarray(x)[mask]

    def down_weighted(self, channel: str) -> np.ndarray:
        """The channel's samples below `residual_model.DOWN_WEIGHTED` (none for l2)."""
        w = self.weights.get(channel)
        if w is None:
            return np.zeros(len(self.residual.get(channel, ())), dtype=bool)
        return w < DOWN_WEIGHTED


def dataset_fits(result) -> list[DatasetFit]:
    """Per-file measured values, fitted predictions and residuals (SI), from the result's
    residuals (no new simulation: fitted = measured + residual, which includes the fitted
    offset, as ``residuals_si`` has the offsets removed), with the offsets and robust
    weights of each file's channels, at each channel's samples present."""
    offset_values = {(o.experiment, o.channel): float(o.value) for o in result.offsets}
    weights = _block_weights(result)
    offsets = {c: 0 for c in result.residuals_si}
    out: list[DatasetFit] = []
    used: set[str] = set()
    for i, e in enumerate(result.problem.experiments):
        res, fitted, meas, keep = {}, {}, {}, {}
        for c in CHANNELS:
            if c in e.measured:
                keep[c] = present(e.measured[c])
                m = np.asarray(e.measured[c], dtype=float)[keep[c]]
                r = np.asarray(result.residuals_si[c][offsets[c]:offsets[c] + len(m)], dtype=float)
                offsets[c] += len(m)
                meas[c], res[c], fitted[c] = m, r, m + r
        ds = e.dataset
        path = str(getattr(ds, "path", e.name))
        stem = slug(Path(path).stem)
        unique, k = stem, 2
        while unique in used:
            unique, k = f"{stem}_{k}", k + 1
        used.add(unique)
        rows = int(getattr(ds, "n_samples", max((len(v) for v in keep.values()), default=0)))
        out.append(DatasetFit(i, path, Path(path).name, unique, e.kind, rows, ds, meas, fitted, res,
                              offsets={c: v for (k, c), v in offset_values.items() if k == i},
                              weights={c: w for (k, c), w in weights.items() if k == i},
                              present={c: m for c, m in keep.items() if not m.all()}))
    return out


def _block_weights(result) -> dict[tuple[int, str], np.ndarray]:
    """The robust weights per (experiment, channel) block (empty for l2): ``sample_weights``
    is per row of the residual vector, in `FitProblem.blocks` order."""
    if result.sample_weights is None:
        return {}
    w = np.asarray(result.sample_weights, dtype=float)
    return {(i, c): w[rows] for i, c, rows in result.problem.blocks()}


def fit_quality(result, fits: list[DatasetFit]) -> list[dict]:
    """Residual statistics per file and channel, in file units."""
    sig = sigma_to_file_units(result.sigma)
    rows = []
    for f in fits:
        for c, r in f.residual.items():
            rf = r / CHANNEL_UNITS[c]
            rms = float(np.sqrt(np.mean(rf ** 2))) if rf.size else math.nan
            rows.append({
                "file": f.path, "dataset": f.index, "channel": c, "unit": CHANNEL_UNIT_LABELS[c],
                "samples": int(rf.size), "rms_residual": rms,
                "mean_residual": float(np.mean(rf)) if rf.size else math.nan,
                "max_abs_residual": float(np.max(np.abs(rf))) if rf.size else math.nan,
                "sigma": sig[c], "rms_over_sigma": rms / sig[c] if sig[c] > 0 else math.nan,
                "down_weighted": int(np.sum(f.down_weighted(c))),
            })
    return rows


def _interval(value: float, stderr: float) -> list:
    """value +- 1.96 stderr (a nuisance quantity enters additively: a symmetric interval);
    [-inf, inf] (null, null in the JSON) for an undetermined one."""
    if not math.isfinite(stderr):
        return [-math.inf, math.inf]
    return [value - 1.959963984540054 * stderr, value + 1.959963984540054 * stderr]


def nuisance_document(result, fits: list[DatasetFit]) -> dict[str, dict]:
    """The ``"nuisance"`` block of params.json (issue 13, items 1 and 3): per file (name
    without folder) its fitted sensor offsets ``offset_<channel>`` in file units (measured =
    true + offset), its fitted initial state ``initial_<state>`` (``initial_theta`` the shaft
    angle alone, by default) and speed offset ``speed_offset`` in SI, each with value,
    standard error, 95 % interval and unit. Empty for a fit without nuisance quantities."""
    names, used = {}, set()
    for f in fits:  # two files of one name in different folders: the second by its path
        names[f.index] = f.name if f.name not in used else f.path
        used.add(f.name)
    out: dict[str, dict] = {}
    for o in result.offsets:
        out.setdefault(names[o.experiment], {})[f"offset_{o.channel}"] = {
            "value": o.value, "stderr": o.stderr, "ci95": _interval(o.value, o.stderr),
            "unit": CHANNEL_UNIT_LABELS[o.channel]}
    for s in getattr(result, "initial_states", ()):
        entry = {"value": s.value, "stderr": s.stderr, "ci95": _interval(s.value, s.stderr), "unit": s.unit}
        if s.name == "initial_phi":  # not an estimate (nuisance.initial_estimates)
            entry["note"] = "not fitted: set from the barrel's force balance (forgotten within microseconds)"
        out.setdefault(names[s.experiment], {})[s.name] = entry
    return out


def sensor_document(result) -> dict[str, dict]:
    """The ``"sensor"`` block of params.json (issue 26, item 2): per lagged channel its
    first-order lag tau (MODEL.md section 5) ``{"lag_s": {"value", "stderr", "ci95", "unit",
    "source"}}``; a fitted tau's interval is exp(log tau +- 1.96 se), it was fitted in log
    space; a held one has null error bars."""
    out = {}
    for g in getattr(result, "sensor_lags", ()):
        out[g.channel] = {"lag_s": {"value": g.value_s, "stderr": g.stderr_s if g.fitted else None,
                                    "ci95": list(g.ci95_s) if g.fitted else None, "unit": "s",
                                    "source": "fitted (--sensor-lag)" if g.fitted else "held (--sensor-lag)"}}
    return out


def loss_document(result) -> dict[str, Any]:
    """The ``"loss"`` block: the loss's name and its tuning constant in noise levels (null for l2)."""
    return {"name": result.loss, "scale": result.loss_scale if result.loss != "l2" else None,
            "scale_unit": "noise levels (sigma)", "down_weighted_below": DOWN_WEIGHTED}


def _cost_definition(loss: str) -> str:
    if loss == "l2":
        return "0.5 * sum(((prediction - measurement) / sigma_channel)^2)"
    return f"sum({loss} rho((prediction - measurement - offset) / sigma_channel, scale))"


def _warnings(result, cov_finite: bool, diagnostics: Diagnostics, chaotic: list[str]) -> list[str]:
    """Convergence, then identifiability (the uncertainty's), the covariance, the chaotic
    traces (`sensitivity_document`), then the residual diagnostics' sentences."""
    warnings = list(result.uncertainty.warnings)
    if not result.converged:
        warnings.insert(0, f"the fit did not converge ({result.status}: {result.message}); the values are "
                           "the best found, not an optimum")
    if not cov_finite:
        warnings.append("the covariance has undetermined directions (null entries): it cannot be sampled "
                        "by ieha tune --robust; fix the undetermined parameters and fit again")
    found = [t.sentence() for t in getattr(result, "variant_tests", ()) if t.significant]
    # A chaotic trace's misfit is named first: the remedies the other sentences name cannot mend it.
    return warnings + list(chaotic) + found + list(diagnostics.warnings)


def sensitivity_document(result, diagnostics: Diagnostics) -> dict[str, Any]:
    """The ``"sensitivity"`` block: each trace's growth of its Jacobian rows from its second
    quarter to its last (`uncertainty.sensitivity`), the criteria, the traces called chaotic,
    and the sentences for those that the fit misfits."""
    misfit = {e["file"] for e in diagnostics.entries if e.get("warned")}
    chaotic = chaotic_traces(result)
    name = lambda i: file_name(result.problem.experiments[i])  # noqa: E731
    return {"growth": {name(i): (g if math.isfinite(g) else None) for i, g in sensitivity_growth(result).items()},
            "limit": GROWTH_LIMIT, "step_growth": STEP_GROWTH, "min_turns": MIN_TURNS,
            "chaotic": [name(i) for i in chaotic], "warnings": chaos_warnings(result, misfit, chaotic)}


def params_document(result, *, fixed: dict[str, float] | None = None,
                    command: Sequence[str] | None = None) -> dict:
    """The ``params.json`` document of a fit (JSON-safe: no NaN/inf, null instead).

    Args:
      result: a `identification.fit.FitResult`.
      fixed: the values the user fixed (``--fix``), to tell them apart from defaults.
      command: the command line, recorded as is.
    """
    unc = result.uncertainty
    free = list(unc.names)
    fixed = dict(fixed or {})
    params = {}
    for name in result.params.active_names:  # the inactive variants' parameters play no part
        info = param_info(name)
        value = float(np.asarray(getattr(result.params, name)))
        entry = {"value": value, "stderr": None, "ci95": None, "unit": info["unit"], "free": name in free,
                 "default": float(info["default"])}
        if name in free:
            i = free.index(name)
            entry["stderr"] = json_number(unc.stderr[i])
            entry["ci95"] = [json_number(unc.ci95[i, 0]), json_number(unc.ci95[i, 1])]
            entry["source"] = "fitted"
        else:
            entry["source"] = "fixed (--fix)" if name in fixed else "default (MODEL.md)"
        params[name] = entry

    transforms = {n: result.problem.transforms[n].as_json() for n in free}
    cov_finite = bool(np.all(np.isfinite(unc.cov_u)))
    fits = dataset_fits(result)
    quality = fit_quality(result, fits)
    datasets = []
    for f in fits:
        datasets.append({
            "path": f.path, "kind": f.kind, "rows": f.rows, "channels": list(f.measured),
            "samples": {c: int(v.size) for c, v in f.measured.items()},
            "rms_residual": {q["channel"]: q["rms_residual"] for q in quality if q["dataset"] == f.index},
            "rms_over_sigma": {q["channel"]: q["rms_over_sigma"] for q in quality if q["dataset"] == f.index},
            "down_weighted": {q["channel"]: q["down_weighted"] for q in quality if q["dataset"] == f.index},
        })
    sig_file = sigma_to_file_units(result.sigma)
    counts = result.problem.channel_counts()
    diagnostics = fit_diagnostics(result)
    sensitivity = sensitivity_document(result, diagnostics)
    best = best_start_index(result)
    V = unc.singular_vectors
    doc = {
        "format": FORMAT,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": list(command) if command is not None else None,
        "parameters": params,
        "mechanisms": list(result.params.mechanisms),
        "free": free,
        "correlation": {"names": free, "matrix": unc.correlation},
        "covariance": {
            "names": free, "transforms": transforms, "matrix": unc.cov_u,
            "u_hat": np.asarray(result.u, dtype=float)[:len(unc.names)], "finite": cov_finite,
            "description": "cov(u) of the fitted coordinates u of the free parameters "
                           "(identification.fit.transforms); null = infinite (undetermined)",
        },
        "sigma": {c: sig_file[c] for c in result.problem.channels},
        "sigma_units": {c: CHANNEL_UNIT_LABELS[c] for c in result.problem.channels},
        "sigma_source": {c: ("given" if c in result.sigma_given else "estimated") for c in result.problem.channels},
        "samples_per_channel": counts,
        "cost": result.cost,
        "cost_definition": _cost_definition(result.loss),
        "log_likelihood": result.log_likelihood,
        "log_likelihood_definition": "sum over channels of the log-likelihood, each estimated channel's noise level "
                                     "profiled out (-N_c/2 log(RSS_c/N_c) - N_c/2 under l2), up to a constant of the "
                                     "sample counts and the loss: what the fit's choices between candidates compare",
        "converged": bool(result.converged),
        "status": result.status,
        "message": result.message,
        "iterations": int(result.iterations),
        "iterations_refit": max(len(result.history) - (result.starts[best].iterations if result.starts else 0), 0),
        "n_simulations": int(result.n_simulations),
        "n_jacobians": int(result.n_jacobians),
        "method": result.method,
        "dt": result.dt,
        "datasets": datasets,
        "fit_quality": quality,
        "singular_values": unc.singular_values,
        "singular_vectors": {"names": free, "matrix": V,
                             "description": "right singular vectors (columns) of the noise-weighted Jacobian, "
                                            "in the fitted coordinates"},
        "nuisance": nuisance_document(result, fits),
        **({"sensor": sensor_document(result)} if getattr(result, "sensor_lags", ()) else {}),
        "loss": loss_document(result),
        "diagnostics": diagnostics.to_json(),
        "sensitivity": sensitivity,
        "variant_tests": {t.name: t.as_json() for t in getattr(result, "variant_tests", ())},
        "warnings": _warnings(result, cov_finite, diagnostics, sensitivity["warnings"]),
        "notes": list(result.notes),
        "starts": [
            {"index": s.index, "start": s.start, "cost": s.cost, "converged": s.converged,
             "iterations": s.iterations, "status": s.status, "values": s.values, "best": s.index == best}
            for s in result.starts],
        "timings": {"compile_s": result.compile_s, "fit_s": result.fit_s},
    }
    return json_safe(doc)


def nuisance_table(doc: dict) -> str:
    """The nuisance quantities of a `params_document` as plain text (``ieha fit`` prints it after
    the parameter table): one line per file and quantity, then the robust loss and its
    down-weighted samples per file and channel. Empty for a plain fit."""
    lines = []

    def g(v, spec):
        return "inf" if v is None else format(v, spec)

    rows = [(f, q, e) for f, quantities in doc.get("nuisance", {}).items() for q, e in quantities.items()]
    if rows:
        width = max(len(f) for f, _, _ in rows)
        lines.append(f"{'file':{width}s} {'quantity':14s} {'value':>13s} {'std. error':>11s}  "
                     f"{'95 % interval':>27s}  unit")
        for f, q, e in rows:
            lo, hi = e["ci95"] if e.get("ci95") else (None, None)
            ci = "(set, not fitted)" if e.get("note") else f"[{'-inf' if lo is None else format(lo, '.4g')}, {g(hi, '.4g')}]"
            se = "-" if e.get("note") else g(e["stderr"], "11.3g")
            lines.append(f"{f:{width}s} {q:14s} {g(e['value'], '13.6g'):>13s} {se:>11s}  "
                         f"{ci:>27s}  {e['unit']}")
    for c, e in doc.get("sensor", {}).items():
        lag = e["lag_s"]
        ci = f"[{g(lag['ci95'][0], '.4g')}, {g(lag['ci95'][1], '.4g')}]" if lag.get("ci95") else "(held)"
        lines.append(f"sensor lag {c}: tau = {g(lag['value'], '.6g')} s, std. error "
                     f"{'-' if lag['stderr'] is None else g(lag['stderr'], '.3g')} s, 95 % interval {ci} s")
    loss = doc.get("loss", {})
    if loss.get("name", "l2") != "l2":
        counts = [f"{Path(q['file']).name} {q['channel']} {q['down_weighted']} of {q['samples']}"
                  for q in doc["fit_quality"]]
        lines.append(f"loss {loss['name']} (scale {loss['scale']:.4g} sigma); down-weighted samples: "
                     + ", ".join(counts))
    return "\n".join(lines)
