"""``ieha design --out DIR``: the bench test that pins the parameters down (issue 16).

Designs X(t) and F_c(t) within the bench's limits by gradient descent on a criterion of
the Fisher information (`identification.design`), scores the reference excitations
against it, and writes DIR/design.csv (the inputs, ready for the bench), DIR/design.json
(predicted standard errors of the design and the references, criterion history,
limits, robustness), DIR/report.md and plots (`identification.report.design`).

Progress goes to stderr, the table of predicted relative standard errors to stdout.
Exit codes (``identification.cli.common``): 0 success, 1 the computation failed
(NaN/inf), 2 bad input (an option value, a file, an existing --out).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from .common import (EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, fail, positive_int, positive_number, status,
                     whole_number)

PROG = "ieha design"
DESCENT_DEFAULTS = {"iterations": 30, "learning_rate": 0.01, "warm_starts": 0, "screen": 200, "screen_draws": 8,
                    "descent_draws": 7, "screen_references": True, "project": True}
"""The defaults of the descent's options (`identification.design.DescentSettings`' fields),
chosen by measurement for ``ieha design`` (docs/design.md; the library's own defaults are
plainer); kept here for the help text without importing JAX. ``project``: every step is judged
after its projection onto the limit on |E| (issue 39): measured at 260 ms on data/'s fit, the
handed-back design's mean score -5.53 against -3.49 when the penalty alone steered the descent
and its result was restored at the end (there the screened start won, -4.88), for 14.7 min
against 7.9 (docs/design.md)."""
E_MAX_FRACTION = 0.96
"""The default limit on |E| along a designed test, as a fraction of the prior's E_max (the
end stops): 20 um inside them at E_max = 0.5 mm, where the stops' spring (MODEL.md's
softplus_k, k = 1e6 1/m) exerts e^-20 of its force, while a test that reaches them needs
a far finer fit step (docs/design.md). Measured at 260 ms (prior fitted on data/, 0.45 mm
on X): 90 % left the descent no room (E overshoots X by ~25 %; criterion E -4.3 against
the chirp's -7.7)."""


def _non_negative_int(text: str) -> int:
    value = whole_number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected 0 or more, got {text!r}")
    return value


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``ieha design`` on the sub-command parsers of ``identification.cli``."""
    p = subparsers.add_parser(
        "design", help="design the bench test that determines the parameters best (design.csv, report)",
        description=(
            "Optimise the spool command X(t) and the load force F_c(t) of a transient bench test, within the "
            "limits and the valve drive's bandwidth, on a criterion of the Fisher information (the exact "
            "Jacobian of the simulated channels at the prior parameters, plus the --with files' information); "
            "compare with reference excitations (step + sine, chirp, PRBS, multisine) of the same duration."),
        epilog="Exit codes: 0 success; 1 the computation failed (NaN/inf); 2 bad input.")
    p.add_argument("--out", metavar="DIR", required=True, help="output directory; new or empty unless --overwrite")
    p.add_argument("--params", metavar="P.json", help="the prior: a fit's params.json (default: MODEL.md defaults)")
    p.add_argument("--duration-s", metavar="T", type=positive_number, default=0.26, help="test duration (default 0.26)")
    p.add_argument("--speed-rpm", metavar="N", type=positive_number, default=3000.0, help="shaft speed (default 3000)")
    p.add_argument("--x-max-mm", metavar="A", type=positive_number, default=0.45,
                   help="limit on the spool command |X| (default 0.45)")
    p.add_argument("--fc-max-N", metavar="F", dest="fc_max_N", type=positive_number, default=150.0,
                   help="limit on the load force |F_c| the bench can apply (default 150)")
    p.add_argument("--e-max-mm", metavar="E", type=_non_negative_number, default=None,
                   help="limit on the barrel's eccentricity |E| along the test: the descent is steered by a "
                        "smooth penalty, and every candidate (design and references) is scaled in X to keep it "
                        "over 32 shaft angles at the prior, so the test stays off the end stops (default: 96 %% "
                        "of the prior's E_max; 0: no limit)")
    p.add_argument("--bandwidth-hz", metavar="B", type=positive_number, default=300.0,
                   help="the valve drive's bandwidth: the signals carry no content much above it (default 300)")
    p.add_argument("--channels", metavar="y_mm,p_bar,e_mm", default="y_mm,p_bar,e_mm", help="the sensors available")
    p.add_argument("--sigma", metavar="ch=v", nargs="+", action="extend", default=[],
                   help="noise level of a channel in its file unit (default: the prior's estimates, else those of "
                        "data/'s synthetic bench)")
    p.add_argument("--with", metavar="FILE", dest="with_files", nargs="+", action="extend", default=[],
                   help="experiments already measured whose information the design adds to (e.g. the steady "
                        "flow curves)")
    p.add_argument("--target", metavar="all|NAME,...", default="all", help="which parameters to pin down")
    p.add_argument("--criterion", choices=("D", "A", "E"), default="E",
                   help="E (default): the log of the largest eigenvalue of the targeted relative covariance, which "
                        "bounds every relative variance (the largest relative standard error); D: its log det; "
                        "A: its trace")
    p.add_argument("--phase", choices=("fit", "zero"), default="fit",
                   help="fit (default): the predictions are those of a fit that fits the test's shaft angle at "
                        "its first sample (ieha fit's default without an encoder column); zero: a fit that knows "
                        "it (an encoder, or ieha fit --phase zero)")
    p.add_argument("--descent-draws", metavar="N", type=_non_negative_int, default=argparse.SUPPRESS,
                   help="the descent minimises the mean criterion over the prior and N parameter sets drawn from "
                        "its covariance (needs a params.json with a covariance; default %s; 0: the prior alone)"
                        % DESCENT_DEFAULTS["descent_draws"])
    p.add_argument("--starts", metavar="N", type=positive_int, default=1,
                   help="multi-start: from the N best references (then random starts); default 1")
    p.add_argument("--workers", metavar="N", type=positive_int, default=1,
                   help="local processes for the starts (default 1: in this process)")
    p.add_argument("--scheduler", metavar="ADDR", default=None,
                   help="run the starts on a Dask cluster at this scheduler address (or $IEHA_SCHEDULER)")
    p.add_argument("--iterations", metavar="N", type=positive_int, default=argparse.SUPPRESS,
                   help="gradient steps per start (default %s)" % DESCENT_DEFAULTS["iterations"])
    p.add_argument("--learning-rate", metavar="S", type=positive_number, default=argparse.SUPPRESS,
                   help="the descent's initial step in coefficient units (halved on overshoot; default %s)"
                        % DESCENT_DEFAULTS["learning_rate"])
    p.add_argument("--limit-route", choices=("project", "restore"), default=argparse.SUPPRESS,
                   help="how the descent meets the limit on |E|: project (default) judges every step after "
                        "scaling its X to keep the limit; restore lets the penalty steer it and scales its result "
                        "at the end (about half the time, a weaker design: docs/design.md)")
    p.add_argument("--warm-starts", metavar="N", type=_non_negative_int, default=argparse.SUPPRESS,
                   help="how many of the starts begin on the best references (default %s; 0: none, every start "
                        "is screened or random)" % DESCENT_DEFAULTS["warm_starts"])
    p.add_argument("--screen", metavar="N", type=_non_negative_int, default=argparse.SUPPRESS,
                   help="random candidates scored by forward mode alone; the random starts are the best of "
                        "them (default %s; 0: plain random starts)" % DESCENT_DEFAULTS["screen"])
    p.add_argument("--screen-draws", metavar="N", type=_non_negative_int, default=argparse.SUPPRESS,
                   help="rank the best screened candidates on their mean criterion over N parameter sets drawn "
                        "from the prior's covariance as well (needs a params.json with a covariance; default %s)"
                        % DESCENT_DEFAULTS["screen_draws"])
    p.add_argument("--fit-dt", metavar="S", type=positive_number, default=None,
                   help="the step of the fit that will analyse the test (ieha fit --dt): the information, the "
                        "descent and the predictions are computed at it (default: the fit's default step)")
    p.add_argument("--robust", metavar="N", type=whole_number, default=8,
                   help="parameter sets drawn from the prior's covariance for the robustness check (default 8; "
                        "0: none; needs a params.json with a covariance)")
    p.add_argument("--seed", metavar="N", type=whole_number, default=0, help="random seed (default 0)")
    p.add_argument("--overwrite", action="store_true", help="write into an existing non-empty --out")
    return p


def _non_negative_number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected 0 or a positive number, got {text!r}")
    return value


class _InputError(ValueError):
    pass


def _parse_channels(text: str) -> tuple[str, ...]:
    from ..design import TRACE_CHANNELS

    chans = tuple(c.strip() for c in text.split(",") if c.strip())
    bad = [c for c in chans if c not in TRACE_CHANNELS]
    if bad or not chans or len(set(chans)) != len(chans):
        raise _InputError(f"--channels: expected distinct names among {', '.join(TRACE_CHANNELS)}, got {text!r}")
    return tuple(c for c in TRACE_CHANNELS if c in chans)


def _parse_sigma(items) -> dict[str, float]:
    from ..data.experiments import CHANNEL_SI

    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name not in CHANNEL_SI:
            raise _InputError(f"--sigma: expected channel=value with a channel among {', '.join(CHANNEL_SI)}, "
                              f"got {item!r}")
        try:
            v = float(value)
        except ValueError:
            raise _InputError(f"--sigma {name}: expected a number, got {value!r}") from None
        if not math.isfinite(v) or v <= 0:
            raise _InputError(f"--sigma {name}: the noise level must be positive, got {value!r}")
        out[name] = v * CHANNEL_SI[name]
    return out


def _parse_target(text: str, free) -> tuple[str, ...]:
    if text.strip() == "all":
        return tuple(free)
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in free]
    if bad or not names or len(set(names)) != len(names):
        raise _InputError(f"--target: expected 'all' or distinct names among {', '.join(free)}, got {text!r}")
    return names


def _check_out(out: Path, overwrite: bool) -> str | None:
    if out.exists() and not out.is_dir():
        return f"--out {out} exists and is not a directory"
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        return f"--out {out} exists and is not empty; pass --overwrite to write into it, or choose another directory"
    return None


def _prior(args):
    """(prior Params, its document or None, its noise levels in SI)."""
    from ..data.experiments import CHANNEL_SI
    from ..data.params_io import read_fit_document, read_params
    from ..data.synthetic import NOISE

    if args.params is None:
        return read_params(None), None, {c: v * CHANNEL_SI[c] for c, v in NOISE.items()}, "synthetic bench (NOISE)"
    doc = read_fit_document(args.params)
    block = doc.get("sigma") or doc.get("noise") or {}
    sigma = {c: float(v) * CHANNEL_SI[c] for c, v in block.items() if c in CHANNEL_SI}
    sigma = {**{c: v * CHANNEL_SI[c] for c, v in NOISE.items() if c not in sigma}, **sigma}
    return read_params(args.params), doc, sigma, "the prior's estimates"


def build_problem(args):
    """The validated inputs of the design: (problem, limits, covariance or None, sigma sources)."""
    from ..data.csv_files import DataError, load_datasets
    from ..design import DesignProblem, SignalLimits, default_free, with_information
    from ..data.params_io import ParamsFileError
    from ..uncertainty.sampling import read_covariance

    limits = SignalLimits(duration=args.duration_s, omega=args.speed_rpm * 2 * math.pi / 60,
                          x_max=args.x_max_mm * 1e-3, fc_max=args.fc_max_N, bandwidth=args.bandwidth_hz)
    if args.duration_s < 0.01:
        raise _InputError(f"--duration-s: a test of at least 0.01 s is needed, got {args.duration_s:g}")
    if args.bandwidth_hz * args.duration_s < 1.0 or args.bandwidth_hz > 1000.0:
        raise _InputError(f"--bandwidth-hz: expected 1/duration .. 1000 Hz (the 10 kHz grid), got {args.bandwidth_hz:g}")
    channels = _parse_channels(args.channels)
    given = _parse_sigma(args.sigma)
    try:
        prior, doc, sigma, source = _prior(args)
    except (ParamsFileError, OSError, ValueError) as exc:
        raise _InputError(f"--params: {exc}") from None
    sigma = {**sigma, **given}
    sources = {c: ("given (--sigma)" if c in given else source) for c in sigma}
    free = default_free()
    target = _parse_target(args.target, free)
    try:
        datasets = load_datasets(args.with_files) if args.with_files else []
    except DataError as exc:
        raise _InputError(f"--with: {exc}") from None
    info, _ = with_information(datasets, prior, free, sigma)
    e_max = E_MAX_FRACTION * float(prior.E_max) if args.e_max_mm is None else args.e_max_mm * 1e-3
    problem = DesignProblem(prior, free, target, channels, {c: sigma[c] for c in channels}, limits.times(),
                            limits.omega, info, args.criterion, fit_phase=getattr(args, "phase", "fit") == "fit",
                            e_max=e_max if e_max > 0 else None)
    cov = None
    if doc is not None and args.robust > 0 and isinstance(doc.get("covariance"), dict):
        try:
            cov = read_covariance(doc, prior)
        except ValueError:
            cov = None
    return problem, limits, cov, sources


def _executor(args):
    """The executor of the starts (`identification.engine`, issue 14) when there are several:
    serial here unless --workers or a scheduler asks for more; None for one start (the
    descent then reports every iteration)."""
    if args.starts <= 1:
        return None
    try:
        from ..engine import SCHEDULER_ENV, SerialExecutor, make_executor
    except ImportError:  # the engine of issue 14 is not in this tree: the starts run here
        return None
    if args.workers <= 1 and not (args.scheduler or os.environ.get(SCHEDULER_ENV)):
        return SerialExecutor()
    try:
        from .worker import init_worker
    except ImportError:
        init_worker = None
    return make_executor(args.scheduler, workers=min(args.workers, args.starts), initializer=init_worker)


def command_line(args) -> list[str]:
    return ["ieha", "design"] + sys.argv[2:] if sys.argv[1:2] == ["design"] else ["ieha", "design", "--out", args.out]


def descent_settings(args):
    """The descent's settings: the options given, else `DESCENT_DEFAULTS`."""
    from ..design import DescentSettings

    chosen = {k: getattr(args, k, v) for k, v in DESCENT_DEFAULTS.items()}
    if hasattr(args, "limit_route"):
        chosen["project"] = args.limit_route == "project"
    return DescentSettings(starts=args.starts, seed=args.seed, **chosen,
                           **({} if args.fit_dt is None else {"dt": args.fit_dt}))


def run(args: argparse.Namespace) -> int:
    from ..design import run_design
    from ..report.design import write_design

    out = Path(args.out)
    problem_msg = _check_out(out, args.overwrite)
    if problem_msg:
        return fail(PROG, problem_msg, EXIT_BAD_INPUT)
    if args.robust < 0:
        return fail(PROG, f"--robust: expected 0 or more parameter sets, got {args.robust}", EXIT_BAD_INPUT)
    try:
        problem, limits, cov, sources = build_problem(args)
    except _InputError as exc:
        return fail(PROG, str(exc), EXIT_BAD_INPUT)
    status(PROG, f"{limits.duration:g} s test, criterion {problem.criterion}, targets {', '.join(problem.target)}, "
                 f"channels {', '.join(problem.channels)}, with {len(args.with_files)} file(s)")

    def on_iteration(rec):
        if rec.iteration % 10 == 0:
            status(PROG, f"start {rec.start + 1} iter {rec.iteration:4d}: criterion {rec.criterion:.5g}  "
                         f"|grad| {rec.grad_norm:.3g}  ({rec.elapsed_s:.0f} s)")

    settings = descent_settings(args)
    executor = _executor(args)
    try:
        study = run_design(problem, limits, settings, covariance=cov, robustness_draws=args.robust if cov else 0,
                           progress=lambda s: status(PROG, s), on_iteration=on_iteration, executor=executor)
    except FloatingPointError as exc:
        return fail(PROG, f"the design failed: {exc}", EXIT_FAILED)
    finally:
        if executor is not None:
            executor.close()
    files = write_design(out, study, command=command_line(args), with_files=args.with_files, sigma_source=sources)
    status(PROG, f"wrote {', '.join(files)} in {out}")
    _print_table(study)
    return EXIT_OK


def _print_table(study) -> None:
    names = study.problem.free
    tests = {"handed back": study.prediction}
    tests.update({fam: r.prediction for fam, r in study.references.items()})
    print(f"{'predicted rel. stderr [%]':<26}" + "".join(f"{k:>12}" for k in tests))
    for n in names:
        print(f"{n:<26}" + "".join(f"{100 * p.rel_stderr[n]:>12.3g}" for p in tests.values()))
    print(f"{'criterion ' + study.problem.criterion:<26}" + "".join(f"{p.criterion:>12.4g}" for p in tests.values()))
    print(f"{'largest |E| [mm]':<26}" + "".join(f"{1e3 * p.e_peak:>12.3g}" for p in tests.values()))
    _print_verdict(study)
    from ..report.design import bound_passed

    stops, limit = float(study.problem.prior.E_max), study.problem.e_max
    peak = study.prediction.e_peak
    # Held within the limit over the judged angles where a candidate keeps it; say when not.
    passed = bound_passed(peak, stops, limit)
    if passed is not None and passed[0] == "stops":
        print(f"note: at the prior the handed-back test drives the barrel {1e6 * passed[1]:.1f} um into its "
              f"end stops (|E| up to {1e3 * peak:.3g} mm): fit its data at design.json's fit_dt_s")
    elif passed is not None:
        print(f"note: at the prior the handed-back test passes the limit on |E| ({1e3 * limit:.3g} mm) by "
              f"{1e6 * passed[1]:.1f} um, short of the end stops")
    if study.over_phases:
        worst = [p.worst_rel_stderr[1] for p in study.over_phases]
        peaks = [p.e_peak for p in study.over_phases]
        print(f"the design over the shaft angle at the first sample ({len(worst)} angles): largest rel. stderr "
              f"{100 * min(worst):.3g} .. {100 * max(worst):.3g} %, largest |E| {1e3 * min(peaks):.3g} .. "
              f"{1e3 * max(peaks):.3g} mm" + (" (in the end stops at some angles)" if max(peaks) > stops else ""))


def _print_verdict(study) -> None:
    """Every candidate's peak |E| over the judged angles and mean score, the winner, the gain
    in words (issue 39; `identification.design.verdict`)."""
    candidates = getattr(study, "candidates", ())
    if not candidates:
        return
    first = candidates[0].limit
    where = "" if first is None else f" over {first.n_grid} shaft angles"
    rows = [("candidate", "X level", f"peak |E|{where} [mm]", "mean score", "largest rel. stderr [%]")]
    for c in candidates:
        peak = "-" if c.limit is None else f"{1e3 * c.limit.peak:.4f}" + ("" if c.admissible else " (over)")
        rows.append((c.label + (" *" if c is study.chosen else ""), f"{c.level:.3g}", peak, f"{c.mean_score:.4g}",
                     f"{100 * c.mean_worst_rel_stderr:.3g}"))
    widths = [max(len(r[k]) for r in rows) for k in range(len(rows[0]))]
    for r in rows:  # columns two spaces apart, the label left and the numbers right
        print("  ".join([r[0].ljust(widths[0])] + [cell.rjust(w) for cell, w in zip(r[1:], widths[1:])]))
    if study.chosen is not None and study.chosen.limit is not None:
        lim = study.chosen.limit
        print(f"handed back (*): peak |E| {1e3 * lim.peak:.4f} mm over {lim.n_grid} shaft angles at the prior "
              f"(and {len(lim.angles) - lim.n_grid} between its largest), "
              f"limit {1e3 * lim.limit:.3g} mm, margin {1e6 * lim.margin:.1f} um"
              + ("" if lim.within else " (NOT kept: no candidate keeps the limit)"))
    if study.gain:
        print(study.gain["sentence"])
