"""The results of a fit as files: ``params.json``, ``report.md`` and PNG plots (issue 3, item 5),
and the parameter table that ``ieha fit`` prints.

The pieces live beside this module, re-exported here:

* `fit_document`: `params_document` (the ``params.json`` document) and `dataset_fits` (each
  file's measured, fitted and residual channels, which the plots and the report read);
* `fit_plots`: `make_plots`, every figure as PNG bytes;
* `fit_markdown`: `markdown_report`, one function per section.

This module writes them, each file atomically (temp file + rename): `write_params`,
`write_report`, `write_outputs`. Nothing here prints; the CLI (`identification.cli.fit`) does.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Sequence

from ieha_jax import UNKNOWN_PARAMS

from ..fit.optimize import IterationInfo
from ..data.params_io import write_bytes_atomic, write_json_atomic, write_text_atomic
from .common import Plot
from .fit_document import CHANNEL_NAMES, FORMAT, DatasetFit, dataset_fits, params_document
from .fit_markdown import METHOD_NAMES, markdown_report
from .fit_plots import make_plots, steady_axis


@dataclasses.dataclass(frozen=True)
class WrittenFiles:
    """The paths `write_outputs` wrote."""

    params_json: Path
    report_md: Path | None
    plots: list[Path]


def write_params(result, out_dir: str | os.PathLike, *, fixed=None, command=None) -> tuple[Path, dict]:
    """Write ``out_dir/params.json`` atomically; returns its path and the document."""
    doc = params_document(result, fixed=fixed, command=command)
    path = Path(out_dir) / "params.json"
    write_json_atomic(path, doc)
    return path, doc


def write_report(result, out_dir: str | os.PathLike, doc: dict, *,
                 iteration_log: Sequence[tuple[int, IterationInfo]] | None = None) -> tuple[Path, list[Path]]:
    """Write the PNG plots and ``report.md`` (each atomically); returns their paths."""
    out_dir = Path(out_dir)
    plots = make_plots(result, iteration_log=iteration_log)
    paths = []
    for p in plots:
        path = out_dir / p.filename
        write_bytes_atomic(path, p.png)
        paths.append(path)
    md = out_dir / "report.md"
    write_text_atomic(md, markdown_report(result, doc, plots))
    return md, paths


def write_outputs(result, out_dir: str | os.PathLike, *, fixed=None, command=None,
                  iteration_log=None) -> WrittenFiles:
    """``params.json`` first (the result), then the plots and ``report.md``."""
    pj, doc = write_params(result, out_dir, fixed=fixed, command=command)
    md, plots = write_report(result, out_dir, doc, iteration_log=iteration_log)
    return WrittenFiles(pj, md, plots)


def parameter_table(doc: dict) -> str:
    """The parameter table of a `params_document` as plain text: the free parameters, then the
    fixed unknowns and any fixed parameter that differs from its default; the noise levels
    and the cost."""
    P = doc["parameters"]
    lines = [f"{'parameter':10s} {'value':>13s} {'std. error':>11s}  {'95 % interval':>27s}  {'unit':12s} status"]

    def f(v, spec):
        return "inf" if v is None else format(v, spec)

    free = doc["free"]
    for n in free:
        e = P[n]
        lo, hi = e["ci95"] or (None, None)
        ci = f"[{f(lo, '.4g')}, {f(hi, '.4g')}]"
        lines.append(f"{n:10s} {e['value']:13.6g} {f(e['stderr'], '11.3g'):>11s}  {ci:>27s}  {e['unit']:12s} free")
    others = [n for n in P if n not in free and (n in UNKNOWN_PARAMS or P[n]["value"] != P[n]["default"])]
    for n in others:
        e = P[n]
        lines.append(f"{n:10s} {e['value']:13.6g} {'':>11s}  {'':>27s}  {e['unit']:12s} {e['source']}")
    lines.append("noise: " + ", ".join(f"{c} = {v:.4g} {doc['sigma_units'][c]} ({doc['sigma_source'][c]})"
                                      for c, v in doc["sigma"].items()))
    how = "converged" if doc["converged"] else f"NOT CONVERGED ({doc.get('status', 'unknown')})"
    lines.append(f"cost {doc['cost']:.6g}, {how}, "
                 f"{doc['iterations']} iterations, method {doc['method']}")
    return "\n".join(lines)


__all__ = ["CHANNEL_NAMES", "FORMAT", "METHOD_NAMES", "DatasetFit", "Plot", "WrittenFiles", "dataset_fits",
           "make_plots", "markdown_report", "parameter_table", "params_document", "steady_axis",
           "write_outputs", "write_params", "write_report"]
