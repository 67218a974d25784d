"""``ieha fit ... --validate FILE``: fit, then validate on held-out files in the same run
(issue 37). The held-out files are read before the fit (a bad file is refused before
minutes of fitting); after the fit's outputs are written, the validation writes
validation.json and its plots into the fit's directory and appends its section to
report.md (`identification.report.validation`).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from .common import EXIT_BAD_INPUT, CommandError, status

PROG = "ieha fit"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--validate", metavar="FILE", action="append", default=[],
                   help="after the fit, predict this held-out file at the fitted parameters and score it against "
                        "the prediction band (as ieha validate; repeatable): validation.json, a plot per file and "
                        "a section of report.md")


def command_args(args) -> list[str]:
    out: list[str] = []
    for f in getattr(args, "validate", None) or ():
        out += ["--validate", str(f)]
    return out


def load_held_out(args) -> list:
    """The ``--validate`` files, loaded and announced; a file also fitted is refused."""
    files = getattr(args, "validate", None) or []
    if not files:
        return []
    fitted = {Path(f).resolve() for f in args.files}
    both = [f for f in files if Path(f).resolve() in fitted]
    if both:
        raise CommandError(f"--validate {both[0]}: the file is also fitted; a validation file must be held out of "
                           "the fit", EXIT_BAD_INPUT)
    from .validate import load_files

    return load_files(files)


def validate_after_fit(args, result, datasets: list, out: Path) -> None:
    """Validate the fit on the held-out files; write into ``out`` beside the fit's files."""
    if not datasets:
        return
    from ..data.params_io import write_text_atomic
    from ..report.validation import markdown_section, summary_table, write_validation
    from ..validation import from_result, settings_of_result
    from .validate import report_verdict, run_validation

    model = dataclasses.replace(from_result(result, settings_of_result(result, getattr(args, "phase", "fit"))),
                                source=str(out / "params.json"))
    v = run_validation(datasets, model, prog=PROG)
    try:
        written, _, plots = write_validation(v, out, params=str(out / "params.json"), command=None, report=False)
        report = out / "report.md"
        text = report.read_text(encoding="utf-8") if report.exists() else ""
        write_text_atomic(report, text.rstrip("\n") + "\n\n" + markdown_section(v, params="params.json", plots=plots))
    except OSError as exc:
        raise CommandError(f"cannot write the validation into {out} ({exc.strerror or exc}); the fit's files are "
                           "written", EXIT_BAD_INPUT) from None
    status(PROG, f"wrote {', '.join(p.name for p in written)} and the validation section of report.md")
    print(summary_table(v), flush=True)
    report_verdict(v, prog=PROG)
