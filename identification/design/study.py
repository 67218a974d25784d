"""The whole experiment design: references, descent, final prediction, robustness (issue 16).

`run_design` is what ``ieha design`` computes: the reference excitations' sweeps scored
on the criterion (each family keeps its best setting), the designed signals by gradient
descent warm-started from the best references, their predicted standard errors at the fit's step, and the robustness of the
design and of the best references: the criterion and the largest relative standard
error re-evaluated at parameter sets drawn from the prior's covariance
(`identification.uncertainty.sampling`). Returns data; nothing prints.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from ..uncertainty.sampling import Covariance, member, sample_params

from .eccentricity import LimitCheck, make_eccentricity_function, scale_to_limit
from .information import INNER_DT, DesignProblem, Prediction, make_information_function, predict
from .optimize import DescentSettings, DesignResult, IterationRecord, design_signals, judged_points
from .signals import DesignSignals, Reference, SignalLimits, reference_signals
from .verdict import Candidate, choose, gain, judge


PHASES_REPORTED = 8
"""Shaft angles at which the design's prediction is reported (`DesignStudy.over_phases`)."""


@dataclasses.dataclass(frozen=True)
class ScoredReference:
    reference: Reference
    prediction: Prediction
    sweep: tuple[tuple[dict, float], ...]
    """(setting, criterion plus eccentricity penalty) of every setting tried."""
    limit: LimitCheck | None = None
    """Its peak |E| over the judged shaft angles, at the X level that keeps the limit
    (`eccentricity.scale_to_limit`); None without a limit on |E|."""


@dataclasses.dataclass(frozen=True)
class Robustness:
    """The criterion and the largest relative stderr at draws from the prior's covariance."""

    n_draws: int
    criterion: dict[str, list[float]]
    """{test label: criterion (plus the eccentricity penalty) at each draw}."""
    worst_rel_stderr: dict[str, list[float]]


@dataclasses.dataclass(frozen=True)
class DesignStudy:
    problem: DesignProblem
    limits: SignalLimits
    design: DesignResult
    prediction: Prediction
    references: dict[str, ScoredReference]
    robustness: Robustness | None
    dt: float = INNER_DT
    """The simulation step of the information and predictions [s]: the fit of the test's
    data should use it (``ieha fit --dt``), its integrator error being part of what was
    predicted."""
    descent_draws: int = 0
    """How many parameter sets besides the prior's the descent averaged over (its history
    is their mean score)."""
    over_phases: tuple[Prediction, ...] = ()
    """The design's prediction at the prior with the test run at `PHASES_REPORTED` shaft
    angles spread over the turn (`spread_phases`): a bench without an encoder index does not
    choose the angle, and the standard errors depend on it."""
    chosen: Candidate | None = None
    """The handed-back test (`verdict.choose`): the descent's result, the screened start or a
    reference, whichever keeps the limit with the lowest mean score; ``prediction`` and
    ``over_phases`` are its."""
    candidates: tuple[Candidate, ...] = ()
    gain: dict | None = None
    """`verdict.gain`: the winner and the ratio to the best reference, in numbers and words."""

    @property
    def x(self) -> np.ndarray:
        """The handed-back test's X [m] (the descent's when nothing was judged)."""
        return self.design.x if self.chosen is None else self.chosen.x

    @property
    def fc(self) -> np.ndarray:
        return self.design.fc if self.chosen is None else self.chosen.fc


def scaled_reference(problem: DesignProblem, reference: Reference, ecc_fn) -> tuple[Reference, LimitCheck]:
    """The reference with its X scaled to keep the limit on |E| over the judged shaft angles
    (`eccentricity.scale_to_limit`; its setting gains ``x_level`` when scaled), and its check.
    The low-pass is linear, so the level times the low-passed X is the reference made at it."""
    x, check = scale_to_limit(problem, reference.x, reference.fc, ecc_fn)
    if check.level >= 1.0:
        return reference, check
    level = check.level
    return dataclasses.replace(reference, setting={**reference.setting, "x_level": float(f"{level:.3g}")}, x=x,
                               x_unit=level * reference.x_unit), check


def score_references(problem: DesignProblem, limits: SignalLimits, info_fn, ecc_fn=None) -> dict[str, ScoredReference]:
    """Each family's best setting on the score (the criterion plus the penalty on |E|),
    with its prediction; with a limit on |E| and ``ecc_fn`` (`eccentricity.make_eccentricity_function`),
    every setting is first scaled in X to keep the limit over the judged shaft angles
    (issue 39, item 1: the references are held to the design's rule; this replaces the
    earlier sweep of X at 80 % and 65 %, which left the chirp 36 um and the PRBS 22 um into
    the stops at some angles)."""
    out = {}
    for family, refs in reference_signals(limits).items():
        checks = [None] * len(refs)
        if problem.e_max is not None and ecc_fn is not None:
            scaled = [scaled_reference(problem, r, ecc_fn) for r in refs]
            refs, checks = [r for r, _ in scaled], [c for _, c in scaled]
        preds = [predict(problem, r.x, r.fc, info_fn=info_fn) for r in refs]
        finite = [i for i, p in enumerate(preds) if np.isfinite(p.score) and (checks[i] is None or checks[i].within)]
        if not finite:
            continue
        best = min(finite, key=lambda i: preds[i].score)
        out[family] = ScoredReference(refs[best], preds[best],
                                      tuple((r.setting, p.score) for r, p in zip(refs, preds)), checks[best])
    return out


SCREEN_KINDS = ("noise", "tones", "soft tones")
"""The screened draws' kinds, in turn: band-limited noise, squashed tones (near-square waves
at the limit) and soft tones (`SOFT_TONE_GAINS`: near-sines below the limit, which a limit on
|E| leaves room for: the barrel overshoots a square wave of X by ~25 %)."""
SOFT_TONE_GAINS = (0.6, 2.0)


def screen_random_starts(problem: DesignProblem, signals: DesignSignals, settings: DescentSettings,
                         info_fn) -> list[tuple[str, np.ndarray, np.ndarray, float]]:
    """``settings.screen`` random draws, in turn band-limited noise
    (`DesignSignals.random_coefficients`, scale ``settings.start_scale``), squashed tones
    and soft tones (`DesignSignals.tone_coefficients`, `SCREEN_KINDS`), seed ``settings.seed``, scored on the
    criterion by forward mode alone, best first: (label, coefficients, zero offset,
    criterion). The draws' criteria spread over several units at 260 ms
    (`DescentSettings.screen`) and a gradient costs ~25 forward evaluations, so the
    descent starts from the best draws."""
    rng = np.random.default_rng(settings.seed)
    zero = np.zeros((2, len(problem.times)))
    scored = []
    for k in range(settings.screen):
        kind = SCREEN_KINDS[k % len(SCREEN_KINDS)]
        if kind == "noise":
            c = signals.random_coefficients(rng, settings.start_scale)
        else:
            c = signals.tone_coefficients(rng, SOFT_TONE_GAINS if kind == "soft tones" else (2.0, 6.0))
        x, fc = (np.asarray(a) for a in signals.signals(c))
        crit = predict(problem, x, fc, info_fn=info_fn).score
        if np.isfinite(crit):
            scored.append((f"screened draw {k} ({kind})", c, zero, float(crit)))
    return sorted(scored, key=lambda e: e[3])


def rerank_robustly(problem: DesignProblem, signals: DesignSignals, settings: DescentSettings, info_fn,
                    screened: list, covariance: Covariance) -> list[tuple[str, np.ndarray, np.ndarray, float]]:
    """The best ``settings.screen_rescored`` screened draws, ranked on their mean criterion
    over the prior and ``settings.screen_draws`` parameter sets drawn from its covariance
    (`DescentSettings.screen_draws`; other draws than the reported robustness's), best
    first, the mean in place of the criterion."""
    top = screened[:settings.screen_rescored]
    tests = {label: tuple(np.asarray(a) for a in signals.signals(c, offset)) for label, c, offset, _ in top}
    rob = robustness(problem, tests, covariance, settings.screen_draws, info_fn, seed=settings.seed + 1)
    means = {label: float(np.mean([crit] + rob.criterion[label])) for label, _, _, crit in top}
    return sorted(((label, c, offset, means[label]) for label, c, offset, _ in top), key=lambda e: e[3])


def draw_coordinates(problem: DesignProblem, cov: Covariance, n_draws: int, *, seed: int) -> np.ndarray:
    """(n_draws, n_free): the fit's coordinates of parameter sets drawn from the prior's
    covariance (`identification.uncertainty.sampling.sample_params`)."""
    return _coordinates_of(problem, sample_params(problem.prior, cov, n_draws, seed=seed), n_draws)


def _coordinates_of(problem: DesignProblem, draws, n_draws: int) -> np.ndarray:
    """(n_draws, n_free): the fit's coordinates of a batch of parameter sets."""
    return np.array([[float(problem.transforms[n].to_coord(float(getattr(member(draws, i), n))))
                      for n in problem.free] for i in range(n_draws)]).reshape(n_draws, len(problem.free))


def spread_phases(n: int, first: float = 0.0) -> np.ndarray:
    """n shaft angles at the first sample [rad], evenly over the turn from ``first``: the
    angles of the draws (stratified rather than random, so few draws cover the turn)."""
    return (first + 2.0 * np.pi * np.arange(n) / max(n, 1)) % (2.0 * np.pi)


def robustness(problem: DesignProblem, tests: dict[str, tuple[np.ndarray, np.ndarray]], cov: Covariance,
               n_draws: int, info_fn, *, seed: int = 0) -> Robustness:
    """Criterion and largest relative stderr of each test at ``n_draws`` parameter sets
    drawn from the prior's covariance, each run at its own shaft angle (`spread_phases`,
    half a spacing from 0, so none is the prior's angle), the same draws for every test."""
    draws = sample_params(problem.prior, cov, n_draws, seed=seed)
    crit: dict[str, list[float]] = {k: [] for k in tests}
    worst: dict[str, list[float]] = {k: [] for k in tests}
    phases = spread_phases(n_draws, first=np.pi / max(n_draws, 1))
    for i, u_i in enumerate(_coordinates_of(problem, draws, n_draws)):
        local = dataclasses.replace(problem, prior=member(draws, i))
        for label, (x, fc) in tests.items():
            pred = predict(local, x, fc, info_fn=info_fn, u=u_i, theta0=float(phases[i]))
            crit[label].append(pred.score)
            worst[label].append(pred.worst_rel_stderr[1])
    return Robustness(n_draws, crit, worst)


def run_design(problem: DesignProblem, limits: SignalLimits, settings: DescentSettings = DescentSettings(), *,
               covariance: Covariance | None = None, robustness_draws: int = 0,
               progress: Callable[[str], None] | None = None,
               on_iteration: Callable[[IterationRecord], None] | None = None,
               value_and_grad=None, executor=None) -> DesignStudy:
    """References, design, prediction and robustness (module docstring), all at the step
    ``settings.dt`` (the information is not converged in dt: at 260 ms the best screened
    draw at 5e-6 s, -12.76, was -11.53 at 2.5e-6 s and -11.34 at 1.25e-6 s). The descent starts
    from the best references (`optimize.design_signals`' ``warm``), so the design's criterion
    is at most the best reference's, up to the projection's small mismatch; ``executor``
    runs the starts (`identification.engine`; None: here)."""
    say = progress or (lambda s: None)
    info_fn = make_information_function(problem, dt=settings.dt)
    ecc_fn = None if problem.e_max is None else make_eccentricity_function(problem, dt=settings.dt)
    say("scoring the reference excitations (step+sine, chirp, PRBS, multisine sweeps"
        + (", each scaled to keep the limit on |E|" if ecc_fn is not None else "") + ") ...")
    refs = score_references(problem, limits, info_fn, ecc_fn)
    for fam, r in refs.items():
        say(f"reference {r.reference.label}: criterion {r.prediction.criterion:.4g}, largest rel. stderr "
            f"{100 * r.prediction.worst_rel_stderr[1]:.3g} % ({r.prediction.worst_rel_stderr[0]})")
    signals = DesignSignals.build(limits)
    ranked = sorted(refs.values(), key=lambda r: r.prediction.score)
    n_warm = settings.starts if settings.warm_starts is None else min(settings.warm_starts, settings.starts)
    warm = [(r.reference.label, signals.offset_of(r.reference)) for r in ranked[:n_warm]]
    if warm:
        say(f"warm starts: the best references ({', '.join(r.reference.family for r in ranked[:n_warm])}) ...")
    if settings.screen > 0 and len(warm) < settings.starts:
        say(f"screening {settings.screen} random starts on the criterion (forward mode only) ...")
        screened = screen_random_starts(problem, signals, settings, info_fn)
        if ranked and settings.screen_references:
            # the best reference competes with the draws for the start, on the same ranking
            best = ranked[0]
            screened = sorted(screened + [(best.reference.label, np.zeros(signals.n_coefficients),
                                           signals.offset_of(best.reference), best.prediction.score)],
                              key=lambda e: e[3])
        if covariance is not None and settings.screen_draws > 0:
            say(f"re-scoring the best {settings.screen_rescored} at {settings.screen_draws} parameter sets drawn "
                f"from the prior's covariance ...")
            at_prior = {e[0]: e[3] for e in screened}
            screened = rerank_robustly(problem, signals, settings, info_fn, screened, covariance)
            for label, _, _, mean in screened[:4]:
                say(f"  {label}: criterion {at_prior[label]:.4g} at the prior, mean {mean:.4g} with the draws")
        for label, _, _, crit in screened[:settings.starts - len(warm)]:
            say(f"start from {label}: criterion {crit:.4g}")
        warm += [e[:3] for e in screened[:settings.starts - len(warm)]]
        settings = dataclasses.replace(settings, warm_starts=len(warm))
    draws = None
    if settings.descent_draws > 0:
        n = settings.descent_draws
        coords = (np.tile(problem.prior_coords(), (n, 1)) if covariance is None
                  else draw_coordinates(problem, covariance, n, seed=settings.seed + 2))
        draws = np.column_stack([coords, spread_phases(n + 1)[1:]])
        say(f"the descent minimises the mean criterion over the prior and {n} "
            + ("more shaft angles (no covariance to draw parameter sets from)" if covariance is None
               else "parameter sets drawn from its covariance") + ", at shaft angles spread over the turn")
    design = design_signals(problem, signals, settings, warm=warm, executor=executor, on_iteration=on_iteration,
                            progress=say, value_and_grad=value_and_grad, draws=draws, info_fn=info_fn)
    points = judged_points(problem, draws)
    say(f"judging the design, its start and the references on the mean score over {len(points)} point(s)"
        + (", each held to the limit on |E|" if ecc_fn is not None else "") + " ...")
    candidates = judge_candidates(problem, signals, design, warm, refs, points, info_fn, ecc_fn)
    chosen = choose(candidates)
    verdict = gain(chosen, candidates, len(points), drawn=covariance is not None)
    say(verdict["sentence"])
    pred = predict(problem, chosen.x, chosen.fc, info_fn=info_fn)
    # the first angle is 0, the prediction's own
    phased = (pred,) + tuple(predict(problem, chosen.x, chosen.fc, info_fn=info_fn, theta0=float(th))
                             for th in spread_phases(PHASES_REPORTED)[1:])
    rob = None
    if covariance is not None and robustness_draws > 0:
        say(f"robustness: the criterion at {robustness_draws} parameter sets drawn from the prior's covariance ...")
        tests = {"design": (chosen.x, chosen.fc)}
        tests.update({r.reference.label: (r.reference.x, r.reference.fc) for r in refs.values()})
        rob = robustness(problem, tests, covariance, robustness_draws, info_fn, seed=settings.seed)
    return DesignStudy(problem, limits, design, pred, refs, rob, settings.dt, 0 if draws is None else len(draws),
                       phased, chosen, tuple(candidates), verdict)


def judge_candidates(problem: DesignProblem, signals: DesignSignals, design: DesignResult, warm, refs, points,
                     info_fn, ecc_fn) -> list[Candidate]:
    """The candidates for hand-back (issue 39, item 3), each held to the limit on |E|
    (`eccentricity.scale_to_limit`: the design's feasibility restoration) and judged on the
    mean score over ``points`` (`verdict.judge`): the descent's best point (the best of
    every step of every start), the best start's own first point when it was a screened
    draw (a reference's is among the references), and each family's best reference."""
    def held(x, fc):
        if ecc_fn is None:
            return np.asarray(x), None
        return scale_to_limit(problem, x, fc, ecc_fn)

    out = []
    x, check = held(design.x, design.fc)
    out.append(judge(problem, "design", "design", x, design.fc, points, info_fn, check))
    first = next((s for s in design.starts if s.index == design.best_start), None)
    entry = next((e for e in warm if first is not None and e[0] == first.origin), None)
    if entry is not None and len(entry) == 3 and entry[0] not in {r.reference.label for r in refs.values()}:
        sx, sfc = (np.asarray(a) for a in signals.signals(np.asarray(entry[1]), np.asarray(entry[2])))
        sx, check = held(sx, sfc)
        out.append(judge(problem, entry[0], "screen", sx, sfc, points, info_fn, check))
    for fam, r in refs.items():
        out.append(judge(problem, r.reference.label, "reference", r.reference.x, r.reference.fc, points, info_fn,
                         r.limit, fam))
    return out
