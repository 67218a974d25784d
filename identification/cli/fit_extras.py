"""``ieha fit``'s many fits: the starts of ``--starts N`` and, after the fit, ``--profile
NAMES|all`` and ``--compare``, on ``--workers N`` local processes or the Dask cluster at
``--scheduler ADDRESS`` (issue 14).

Kept apart from `identification.cli.fit` so that the fit command changes by a few call
sites only: `add_arguments` (the options), `validate` (exit 2 before the fit),
`command_args` (the command recorded in params.json), `executor_for` (the one executor
of the starts and the extras, closed after them), `run_extras` (the profiles and the
reduced models, as tasks of that executor) and `write_outputs` (params.json with the
additions, the plots, report.md with their sections; also used for the multi-start
waterfall when ``--starts`` > 1).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import time
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from .common import EXIT_BAD_INPUT, EXIT_FAILED, CommandError, positive_int, status

PROG = "ieha fit"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options on ``ieha fit``'s parser."""
    from ..engine import SCHEDULER_ENV

    g = p.add_argument_group("profiles, model comparison and the executor (issue 14)")
    g.add_argument("--profile", metavar="NAMES|all",
                   help="profile likelihood of these free parameters (comma-separated, or 'all'): each held on "
                        "an adaptive grid while the others are re-fitted, until -2 log L rises by 3.84; writes "
                        "profile_ci95 and an identifiability verdict per parameter and a plot each")
    g.add_argument("--compare", action="store_true",
                   help="re-fit without each free loss mechanism (K_leak, omega_c, F_C, b_v, b_e), and without "
                        "each --mechanisms variant, and compare by likelihood ratio, delta AIC and delta BIC")
    g.add_argument("--scheduler", metavar="ADDRESS", default=os.environ.get(SCHEDULER_ENV) or None,
                   help=f"run the starts (--starts), profile and comparison fits on the Dask cluster at this "
                        f"scheduler address "
                        f"(default ${SCHEDULER_ENV}; needs pip install -e \".[cluster]\")")
    g.add_argument("--workers", metavar="N", type=positive_int, default=None,
                   help="local worker processes for those fits when no scheduler is named (default: one per "
                        "core, at most one per fit; 1 runs them in this process)")


def _profile_names(args) -> tuple[str, ...] | None:
    text = getattr(args, "profile", None)
    if text is None:
        return None
    names = [n.strip() for n in text.split(",")]
    if not all(names):
        raise CommandError(f"--profile {text!r}: an empty name; give comma-separated free parameters or 'all'",
                           EXIT_BAD_INPUT)
    return ("all",) if names == ["all"] else tuple(dict.fromkeys(names))


def wanted(args) -> bool:
    """Whether the fit's outputs need this module (profiles, comparison or a waterfall)."""
    return getattr(args, "profile", None) is not None or bool(getattr(args, "compare", False)) or args.starts > 1


def validate(args, free: tuple[str, ...]) -> None:
    """Exit 2 (`CommandError`) for a --profile name that is not free, a robust loss, or a
    scheduler without Dask installed."""
    names = _profile_names(args)
    if names is not None and names != ("all",):
        bad = [n for n in names if n not in free]
        if bad:
            raise CommandError(f"--profile: {', '.join(bad)} not free in this fit; the free parameters are "
                               f"{', '.join(free)} (or give --profile all)", EXIT_BAD_INPUT)
    active = names is not None or args.compare
    if active and getattr(args, "loss", "l2") != "l2":
        raise CommandError("--profile and --compare need the l2 loss: a robust loss's cost is not -2 log L",
                           EXIT_BAD_INPUT)
    if (active or _parallel_starts(args)) and args.scheduler:
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise CommandError(f"--scheduler {args.scheduler}: dask[distributed] is not installed; "
                               "pip install -e \".[cluster]\"", EXIT_BAD_INPUT) from None


def command_args(args) -> list[str]:
    """The options of this module as given (for the command recorded in params.json)."""
    out: list[str] = []
    if getattr(args, "profile", None) is not None:
        out += ["--profile", args.profile]
    if getattr(args, "compare", False):
        out.append("--compare")
    if getattr(args, "scheduler", None):
        out += ["--scheduler", args.scheduler]
    if getattr(args, "workers", None):
        out += ["--workers", str(args.workers)]
    return out


def _executor(args, tasks: int):
    from ..engine import SerialExecutor, make_executor
    from .worker import init_worker

    if not args.scheduler:
        workers = min(args.workers or os.cpu_count() or 1, max(tasks, 1))
        if workers <= 1:
            return SerialExecutor()
        return make_executor(None, workers=workers, initializer=init_worker)
    try:
        return make_executor(args.scheduler, initializer=init_worker)
    except (OSError, RuntimeError, TimeoutError, ValueError) as exc:
        raise CommandError(f"--scheduler {args.scheduler}: cannot connect ({exc})", EXIT_BAD_INPUT) from None


def _parallel_starts(args, phased: bool = False) -> int:
    """The starts that run as executor tasks: all of them for ``--starts`` > 1, except
    with offsets, a robust loss, fitted initial states or shaft phases (``phased``: the
    fit has traces whose phase it fits), whose staged first fit runs its starts in this
    process (`stages.fit`); else 0."""
    plain = (not getattr(args, "offsets", None) and getattr(args, "loss", "l2") == "l2"
             and getattr(args, "initial_state", "rest") == "rest" and not getattr(args, "sensor_lag", None)
             and not phased)
    return args.starts if args.starts > 1 and plain else 0


def _extra_tasks(args, free: tuple[str, ...]) -> int:
    """The profile chains and model variants the options ask for (``free``: the fit's)."""
    from ..uncertainty.comparison import LOSS_MECHANISMS

    names = _profile_names(args)
    chains = 0 if names is None else 2 * len(free if names == ("all",) else [n for n in names if n in free])
    variants = sum(n in free for n in LOSS_MECHANISMS) if args.compare else 0
    return chains + variants


@contextlib.contextmanager
def executor_for(args, free: tuple[str, ...], phased: bool = False):
    """The one executor of the fit's starts and the extras (None when neither asks for
    one), with at most one worker per task; closed on leaving. A dead worker process is
    a failed command (exit 1)."""
    tasks = max(_parallel_starts(args, phased), _extra_tasks(args, free))
    if tasks == 0:
        yield None
        return
    ex = _executor(args, tasks)
    try:
        yield ex
    except BrokenProcessPool as exc:
        raise CommandError(f"a worker process of {ex.name} died ({exc}); nothing written", EXIT_FAILED) from None
    finally:
        ex.close()


def fit_executor(ex):
    """The executor for the fit's starts: None (a loop here, on the fit's own compile)
    for a serial one or none."""
    from ..engine import SerialExecutor

    return None if ex is None or isinstance(ex, SerialExecutor) else ex


def with_variant_tests(result, compile_cache: dict | None = None):
    """The fit with the score tests of the mechanism variants it lacks (issue 36; every
    ``ieha fit`` runs them, `uncertainty.variant_tests`), their program taken from
    ``compile_cache`` where the fit compiled it ahead."""
    from dataclasses import replace

    from ..uncertainty.variant_tests import variant_tests

    return replace(result, variant_tests=variant_tests(result, say=lambda message: status(PROG, message),
                                                       compile_cache=compile_cache))


def run_extras(args, result, datasets=None, *, say=None, executor=None) -> dict | None:
    """The profiles and reduced models the options ask for, as one batch of tasks of
    ``executor`` (`executor_for`'s; without one, an executor built and closed here);
    returns the params.json additions (`report.profile.document_additions`), or None
    when nothing is asked (and no waterfall is due)."""
    from ..report.profile import document_additions
    from ..uncertainty import check_names, mechanisms_of, profile_and_compare

    if not wanted(args):
        return None
    say = say or (lambda m: status(PROG, m))
    names = _profile_names(args)
    if names is None and not args.compare:
        return {}
    chosen = None if names in (None, ("all",)) else names
    n_chains = 0 if names is None else 2 * len(check_names(result, chosen))
    n_tasks = n_chains + (len(mechanisms_of(result)) + len(result.params.mechanisms) if args.compare else 0)
    started = time.perf_counter()
    ex = executor if executor is not None else _executor(args, n_tasks)
    try:
        profiles, comps = profile_and_compare(
            result, () if names is None else chosen, bool(args.compare),
            datasets=datasets, executor=ex, progress=say)
    except ValueError as exc:
        raise CommandError(str(exc), EXIT_BAD_INPUT) from None
    except Exception as exc:  # noqa: BLE001 - a failed worker: the fit is still written
        raise CommandError(f"the profile / comparison fits failed on {ex.name}: {exc}; nothing written",
                           EXIT_FAILED) from None
    finally:
        if executor is None:
            ex.close()
    wall = time.perf_counter() - started
    say(f"profiles and comparison: {wall:.1f} s on {ex.name} ({ex.workers} worker(s))")
    return document_additions(result, profiles, comps, timings={"profile_compare_s": wall},
                              engine=f"{ex.name} ({ex.workers} worker(s))")


def write_outputs(result, out: Path, additions: dict | None, *, fixed, command, iteration_log, otherwise) -> dict:
    """As `identification.cli.fit`'s writer (``otherwise``, used when ``additions`` is
    None), with the additions: params.json (merged), the fit's plots and the profile /
    waterfall plots, then report.md (whose sections read the additions from the
    document). Returns the document."""
    if additions is None:
        return otherwise(result, out, fixed=fixed, command=command, iteration_log=iteration_log)
    from ..data.params_io import write_bytes_atomic, write_json_atomic, write_text_atomic
    from ..report import make_plots, markdown_report, params_document
    from ..report.profile import extra_plots, merge_document

    doc = merge_document(params_document(result, fixed=fixed, command=command), additions)
    try:
        write_json_atomic(out / "params.json", doc)
    except OSError as exc:
        raise CommandError(f"cannot write {out / 'params.json'} ({exc.strerror or exc})", EXIT_BAD_INPUT) from None
    status(PROG, f"wrote {out / 'params.json'}")
    try:
        plots = [*make_plots(result, iteration_log=iteration_log), *extra_plots(doc, result)]
        for p in plots:
            write_bytes_atomic(out / p.filename, p.png)
        write_text_atomic(out / "report.md", markdown_report(result, doc, plots))
    except OSError as exc:
        raise CommandError(f"cannot write the report into {out} ({exc.strerror or exc}); params.json is written",
                           EXIT_BAD_INPUT) from None
    status(PROG, f"wrote {out / 'report.md'} and {len(plots)} plots ({', '.join(p.filename for p in plots)})")
    return doc
