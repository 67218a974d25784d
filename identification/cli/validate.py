"""``ieha validate --params DIR/params.json FILE... --out DIR``: how well a fit predicts files
it has not seen (issue 37).

Each file is predicted at the fit's parameters, held fixed; its own nuisance quantities
are fitted on it with the fit's settings (read from the command that params.json
records). Writes DIR/validation.json, DIR/report.md and a plot per file, and prints a
table. A verdict is a result, not an error: exit 0 either way; 1 where the prediction
failed (NaN), 2 for bad input (a file, a params.json that is not a fit's, the output
directory).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import time
from pathlib import Path

from .common import (EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, CommandError, check_output_dir, fail, positive_seconds,
                     status)

PROG = "ieha validate"


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``ieha validate`` on the sub-command parsers of ``identification.cli``."""
    p = subparsers.add_parser(
        "validate",
        help="score held-out files against a fit's prediction band",
        description=("Predict held-out measurement files at a fit's parameters (held fixed; each file's own shaft "
                     "angle, offsets and first state fitted on it, as the fit had them) and report per file and "
                     "channel the fit percentage, the RMS residual over the fit's noise level, the coverage of the "
                     "95 %% prediction band and a verdict, consistent or inconsistent (docs/validation.md)."),
        epilog="Exit codes: 0 validated (whatever the verdict), 1 the prediction failed, 2 bad input.",
    )
    p.add_argument("files", metavar="FILE", nargs="+", help="held-out measurement CSV files (any mix of kinds)")
    p.add_argument("--params", metavar="params.json", required=True, help="the params.json that ieha fit wrote")
    p.add_argument("--out", metavar="DIR", required=True,
                   help="output directory; must be new or empty unless --overwrite")
    p.add_argument("--dt", metavar="S", type=positive_seconds, default=None,
                   help="simulation step in seconds (default: half the fit's, so that the prediction is the model's "
                        "rather than its integrator's)")
    p.add_argument("--overwrite", action="store_true", help="write into a directory that is not empty")
    return p


def fit_settings(doc: dict):
    """The fit's settings (`identification.validation.Settings`) from the command its
    params.json records, its sensor block and its nuisance block; (settings, note or None)."""
    from ..validation import Settings, held_lags

    lags = held_lags(doc)
    dt = float(doc.get("dt") or Settings().dt)
    command = doc.get("command")
    if isinstance(command, list) and len(command) > 2 and command[:2] == ["ieha", "fit"]:
        from .main import build_parser

        try:
            with contextlib.redirect_stderr(io.StringIO()):
                args, _ = build_parser().parse_known_args([str(c) for c in command[1:]])
        except SystemExit:
            args = None
        if args is not None:
            offsets = tuple(c.strip() for c in args.offsets.split(",") if c.strip()) if args.offsets else ()
            return Settings(offsets=offsets, loss=args.loss, loss_scale=args.loss_scale,
                            initial_state=args.initial_state, phase=args.phase, dt=dt, sensor_lags=lags), None
    offsets = sorted({k[len("offset_"):] for q in (doc.get("nuisance") or {}).values() for k in q
                      if k.startswith("offset_")})
    loss = (doc.get("loss") or {}).get("name", "l2")
    note = ("the params.json records no ieha fit command: the settings come from its nuisance, loss and sensor "
            "blocks (the shaft angle fitted, the initial state at rest)")
    return Settings(offsets=tuple(offsets), loss=loss, loss_scale=(doc.get("loss") or {}).get("scale"), dt=dt,
                    sensor_lags=lags), note


def read_model(path: str):
    """The `FittedModel` of a params.json; `CommandError` (exit 2) naming what is wrong."""
    from ..data.params_io import ParamsFileError, read_fit_document, read_params
    from ..validation import NotAFitError, from_document

    try:
        doc = read_fit_document(path)
        params = read_params(path)
        settings, note = fit_settings(doc)
        return from_document(doc, params, settings, source=str(path)), note
    except (ParamsFileError, NotAFitError) as exc:
        raise CommandError(f"--params {exc}" if not str(exc).startswith(str(path)) else str(exc),
                           EXIT_BAD_INPUT) from None


def load_files(files) -> list:
    from ..data.csv_files import DataError, load_datasets
    from .common import measured_channels

    try:
        datasets = load_datasets(files)
    except DataError as exc:
        raise CommandError(str(exc), EXIT_BAD_INPUT) from None
    for d in datasets:
        status(PROG, f"{d.path}: {d.kind.replace('_', '-')}, {d.n_samples} rows, {measured_channels(d)}")
    return datasets


def run_validation(datasets, model, prog: str = PROG, dt: float | None = None):
    """`identification.validation.validate` with progress lines; exit 1 or 2 as `CommandError`."""
    from ..fit import FitError
    from ..validation import validate
    from ..validation.scoring import held_out_step

    s = model.settings
    status(prog, f"predicting {len(datasets)} held-out file(s) at the parameters of {model.source} "
                 f"({', '.join(model.names)}), dt = {held_out_step(model, dt):g} s; nuisance as the fit "
                 f"had it: phase {s.phase}, initial state "
                 f"{s.initial_state}" + (f", offsets on {', '.join(s.offsets)}" if s.offsets else "")
                 + (f", loss {s.loss}" if s.loss != "l2" else ""))
    try:
        return validate(datasets, model, say=lambda m: status(prog, m), dt=dt)
    except FitError as exc:
        raise CommandError(f"the held-out files' nuisance fit failed: {exc}", EXIT_FAILED) from None
    except ValueError as exc:
        raise CommandError(str(exc), EXIT_BAD_INPUT) from None


def report_verdict(v, prog: str = PROG) -> None:
    """The reasons of every channel that is not consistent, and the overall verdict."""
    for f in v.files:
        for c in f.channels:
            if c.verdict != "consistent":
                status(prog, f"{Path(f.path).name}, {c.channel}: {c.verdict}: {c.reason}")
        for hint in f.hints:  # the fit's diagnostics: what the fit's flags could do about it
            status(prog, f"hint (ieha fit's residual diagnostics): {hint}")
    for note in v.notes:
        status(prog, f"note: {note}")
    status(prog, f"overall: {v.verdict}")


def run(args: argparse.Namespace) -> int:
    """Run ``ieha validate``; returns the exit code."""
    from ..report.validation import summary_table, write_validation

    started = time.perf_counter()
    out = Path(args.out)
    try:
        problem = check_output_dir(out, args.overwrite, [*args.files, args.params],
                                   names=("validation.json", "report.md"))
        if problem:
            raise CommandError(problem, EXIT_BAD_INPUT)
        model, note = read_model(args.params)
        if note:
            status(PROG, f"note: {note}")
        datasets = load_files(args.files)
        v = run_validation(datasets, model, dt=args.dt)
        try:
            written, _, _ = write_validation(v, out, params=str(args.params),
                                          command=["ieha", "validate", *map(str, args.files), "--params",
                                                   str(args.params), "--out", str(out)]
                                          + ([] if args.dt is None else ["--dt", f"{args.dt:g}"]))
        except OSError as exc:
            raise CommandError(f"cannot write into {out} ({exc.strerror or exc})", EXIT_BAD_INPUT) from None
    except CommandError as error:
        return fail(PROG, error.message, error.code)
    status(PROG, f"wrote {', '.join(p.name for p in written)} into {out}")
    print(summary_table(v), flush=True)
    report_verdict(v)
    status(PROG, f"done in {time.perf_counter() - started:.1f} s")
    return EXIT_OK
