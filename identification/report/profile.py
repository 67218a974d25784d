"""The profile likelihoods, model comparison and multi-start waterfall of a fit in its
files (issue 14): params.json entries, figures and report.md sections.

* `document_additions`: per parameter ``"profile_ci95"`` (null for an open side),
  ``"identifiability"`` and ``"profile"`` (the points); ``"model_comparison"``;
  ``"profile_settings"``. `merge_document` puts them into a `params_document`.
* `profile_plot` (one per parameter: the profile, the quadratic approximation of the
  covariance, the chi^2(1) 95 % threshold), `waterfall_plot` (the sorted final costs
  of a multi-start, as pyPESTO draws them).
* `markdown_sections`: the profile-against-Wald table, the figures, the comparison
  table and the waterfall, read from the document alone.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ..uncertainty.profile import CHI2_1_95
from .common import Plot, fmt, json_safe, md_table, new_figure, plain_log_labels, png_bytes, style_axes


def profile_entry(result, p, settings=None) -> dict:
    """One parameter's params.json additions from a `profile.Profile`."""
    t = result.problem.transforms[p.name]
    i = p.index
    se = float(np.sqrt(abs(result.uncertainty.cov_u[i, i]))) if np.asarray(result.uncertainty.cov_u).size else math.inf
    x_hat = float(np.asarray(result.u)[i])
    ends = [None if c is None else float(t.to_value(c)) for c in p.ci_coords]
    quad = ((p.coords - x_hat) / se) ** 2 if (math.isfinite(se) and se > 0) else np.zeros_like(p.coords)
    return {
        "profile_ci95": ends if None in ends else sorted(ends),
        "identifiability": p.identifiability,
        "profile": {
            "coordinate": t.kind,
            "u": p.coords, "values": [float(t.to_value(c)) for c in p.coords], "delta": p.delta,
            "delta_quadratic": quad, "u_hat": x_hat, "se_u": se,
            "sides": {"lower": p.sides[0].reason, "upper": p.sides[1].reason},
            "fits": p.fits, "threshold": CHI2_1_95,
        },
    }


def document_additions(result, profiles: dict | None = None, comparisons: dict | None = None,
                       *, timings: dict | None = None, engine: str | None = None) -> dict:
    """The params.json additions (JSON-safe): {"parameters": {name: entry}, "model_comparison": ...}."""
    out: dict = {}
    if profiles:
        out["parameters"] = {n: profile_entry(result, p) for n, p in profiles.items()}
        out["profile_noise"] = ("Noise levels held at the fit's estimates (the weighted least-squares "
                                "statistic of the Wald interval); Delta = 2 (cost - cost at the optimum)")
    if comparisons:
        out["model_comparison"] = {n: c.as_json() for n, c in comparisons.items()}
    if timings:
        out["timings"] = timings
    if engine:
        out["engine"] = engine
    return json_safe(out)


def merge_document(doc: dict, additions: dict) -> dict:
    """``doc`` with ``additions`` merged (parameters entry by entry, timings key by key)."""
    doc = dict(doc)
    for key, value in additions.items():
        if key in ("parameters", "timings") and isinstance(doc.get(key), dict):
            merged = dict(doc[key])
            for k, v in value.items():
                merged[k] = {**merged.get(k, {}), **v} if isinstance(v, dict) and key == "parameters" else v
            doc[key] = merged
        else:
            doc[key] = value
    return doc


# --- figures ---------------------------------------------------------------------------

def profile_filename(name: str) -> str:
    return f"profile_{name}.png"


def profile_plot(name: str, entry: dict) -> Plot:
    """The profile of one parameter against its quadratic approximation and the threshold."""
    pr = entry["profile"]
    values = np.asarray(pr["values"], dtype=float)
    delta = np.asarray(pr["delta"], dtype=float)
    fig = new_figure(6.0, 4.0)
    ax = fig.add_subplot(1, 1, 1)
    # A log axis only where the profile spans a decade or more (its ticks say nothing on less).
    log_axis = pr["coordinate"] == "log" and values.size and float(values.max() / values.min()) > 10.0
    ax.plot(values, delta, "o-", color="C0", ms=4, label="profile (others re-fitted)")
    if pr.get("se_u") and math.isfinite(pr["se_u"] or math.nan):
        lo, hi = float(np.min(pr["u"])), float(np.max(pr["u"]))
        u = np.linspace(lo, hi, 200)
        from ..fit.transforms import Transform

        t = Transform(pr["coordinate"]) if pr["coordinate"] != "logit" else None
        x = [float(t.to_value(v)) for v in u] if t is not None else np.interp(u, pr["u"], values)
        ax.plot(x, ((u - pr["u_hat"]) / pr["se_u"]) ** 2, "--", color="C1", label="quadratic (covariance)")
    ax.axhline(pr["threshold"], color="C3", lw=1, label=f"chi2(1) 95 % = {pr['threshold']:.2f}")
    for end in entry["profile_ci95"] or ():
        if end is not None:
            ax.axvline(end, color="C3", lw=0.8, ls=":")
    if log_axis:
        ax.set_xscale("log")
        plain_log_labels(ax.xaxis)  # no mathtext to parse (common.plain_log_labels)
    top = max(float(np.max(delta)) if delta.size else 0.0, pr["threshold"]) * 1.15
    ax.set_ylim(-0.05 * top, top)
    ax.set_xlabel(name)
    ax.set_ylabel("Delta = -2 log L rise")
    ax.set_title(f"profile of {name}: {entry['identifiability']}", fontsize=10)
    style_axes(ax)
    ax.legend(loc="best", fontsize=8)
    cap = (f"Profile likelihood of {name}: at each point {name} is held and the other parameters are "
           "re-fitted; Delta is the rise of -2 log L over the optimum (noise levels held). Dashed: the "
           "quadratic approximation of the covariance (the Wald picture); red: the chi2(1) 95 % threshold, "
           "whose crossings (dotted) are the profile interval.")
    return Plot(profile_filename(name), f"profile likelihood of {name}", cap, None, png_bytes(fig))


def waterfall_plot(costs: Sequence[float]) -> Plot:
    """Sorted final costs of the starts: a plateau at the lowest is the global optimum found
    by several starts."""
    c = np.sort(np.asarray([v for v in costs if v is not None and math.isfinite(v)], dtype=float))
    fig = new_figure(6.0, 3.8)
    ax = fig.add_subplot(1, 1, 1)
    if c.size:
        rel = c - c[0] + 1.0
        ax.plot(np.arange(1, c.size + 1), rel, "o-", ms=5)
        ax.set_yscale("log")
        plain_log_labels(ax.yaxis)
    ax.set_xlabel("start (sorted by final cost)")
    ax.set_ylabel("final cost - best + 1")
    ax.set_title(f"multi-start waterfall ({c.size} finite starts)", fontsize=10)
    style_axes(ax)
    cap = ("The starts' final costs, sorted (pyPESTO's waterfall): a flat first step shared by several "
           "starts says the best optimum was found more than once; a staircase says the search ends in "
           "different local minima.")
    return Plot("waterfall.png", "multi-start waterfall", cap, None, png_bytes(fig))


def extra_plots(doc: dict, result=None) -> list[Plot]:
    """The figures of `markdown_sections`: a profile per profiled parameter; the waterfall
    when the fit had more than one start."""
    plots = [profile_plot(n, e) for n, e in doc["parameters"].items() if e.get("profile")]
    costs = [s["cost"] for s in doc.get("starts", [])]
    if len(costs) > 1:
        plots.append(waterfall_plot(costs))
    return plots


# --- report.md ---------------------------------------------------------------------------

def _profile_table(doc: dict) -> list[str]:
    rows = []
    for n, e in doc["parameters"].items():
        if not e.get("profile"):
            continue
        wald = e.get("ci95") or [None, None]
        prof = e["profile_ci95"] or [None, None]

        def ratio(k):
            if None in (wald[k], prof[k], e["value"]) or wald[k] == e["value"]:
                return "n/a"
            return f"{(prof[k] - e['value']) / (wald[k] - e['value']):.3g}"

        rows.append([f"`{n}`", fmt(e["value"], 5), f"[{fmt(wald[0])}, {fmt(wald[1])}]",
                     f"[{'open' if prof[0] is None else fmt(prof[0])}, {'open' if prof[1] is None else fmt(prof[1])}]",
                     f"{ratio(0)} / {ratio(1)}", e["identifiability"], str(e["profile"]["fits"])])
    return [md_table(["parameter", "value", "Wald 95 %", "profile 95 %", "profile / Wald half-widths (lower / upper)",
                      "verdict", "fits"], rows), ""]


def _comparison_table(doc: dict) -> list[str]:
    rows = [[f"`{n}`", fmt(c["lr_statistic"]), fmt(c["p_value"], 3), c.get("reference", "boundary mixture"),
             fmt(c["delta_aic"]), fmt(c["delta_bic"]),
             f"{'**yes**' if c['supported'] else 'no'} (p < {c.get('alpha', 0.05):g})"]
            for n, c in doc["model_comparison"].items()]
    lines = [md_table(["mechanism removed", "LR statistic", "p-value", "reference", "delta AIC", "delta BIC",
                       "supported"], rows), ""]
    for n, c in doc["model_comparison"].items():
        if "estimates" not in c:
            continue
        values = ", ".join(f"{k} = {fmt(e['value'], 4)} {e['unit']} (95 % [{fmt(e['ci95'][0], 3)}, "
                           f"{fmt(e['ci95'][1], 3)}])" for k, e in c["estimates"].items())
        verdict = ("the data support it" if c["supported"] else
                   "the data do **not** support it: the model without it explains them as well, within the "
                   "noise")
        lines += [f"- Variant `{n}` ({values}): {verdict} (p = {fmt(c['p_value'], 3)}).", ""]
    return lines


def markdown_sections(doc: dict, plots: Sequence[Plot] = ()) -> list[str]:
    """## Profile likelihoods, ## Model comparison, ### Multi-start waterfall (those in the
    document; figures only where ``plots`` has them)."""
    written = {p.filename: p for p in plots}

    def _figure(filename: str, title: str) -> list[str]:
        p = written.get(filename)
        return [] if p is None else [f"![{title}]({filename})", "", f"*{p.caption}*", ""]

    lines: list[str] = []
    profiled = [n for n, e in doc["parameters"].items() if e.get("profile")]
    if profiled:
        lines += ["## Profile likelihoods", "",
                  "Each parameter is held on an adaptive grid out from the optimum while the others are "
                  "re-fitted (warm-started, exact Jacobians), until -2 log L rises by the chi2(1) 95 % "
                  "quantile (3.84) or the search bounds are reached. "
                  + doc.get("profile_noise", "") + ". Where the profile and the Wald interval agree, the "
                  "quadratic picture of the covariance can be trusted; a ratio of half-widths away from 1 "
                  "says how far it cannot.", ""]
        lines += _profile_table(doc)
        for n in profiled:
            lines += _figure(profile_filename(n), f"profile likelihood of {n}")
    if doc.get("model_comparison"):
        lines += ["## Model comparison", "",
                  "Each loss mechanism removed in turn (its parameter held at 1e-30 of its fitted value, "
                  "which is 0 to float64 round-off in MODEL.md's equations), the others re-fitted with the "
                  "noise re-estimated. LR = -2 log L(reduced) + 2 log L(full), noise profiled out; its p-value "
                  "is the 50:50 chi2(0):chi2(1) mixture's (the parameter at the edge of its domain). Positive "
                  "delta AIC / BIC favour keeping the mechanism. A mechanism variant of MODEL.md section 6 "
                  "(`--mechanisms`) is removed exactly (F_S = F_C, K_t = 0, n_fill = 2: the model without it), "
                  "its reference distribution is in the table, and it is supported at p < 0.001 "
                  "(docs/model-structure.md).", ""]
        lines += _comparison_table(doc)
    if "waterfall.png" in written:
        lines += ["### Multi-start waterfall", ""]
        lines += _figure("waterfall.png", "multi-start waterfall")
    return lines
