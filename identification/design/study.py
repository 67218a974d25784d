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

from .information import INNER_DT, DesignProblem, Prediction, make_information_function, predict
from .optimize import DescentSettings, DesignResult, IterationRecord, design_signals
from .signals import DesignSignals, Reference, SignalLimits, reference_signals


@dataclasses.dataclass(frozen=True)
class ScoredReference:
    reference: Reference
    prediction: Prediction
    sweep: tuple[tuple[dict, float], ...]
    """(setting, criterion) of every setting tried."""


@dataclasses.dataclass(frozen=True)
class Robustness:
    """The criterion and the largest relative stderr at draws from the prior's covariance."""

    n_draws: int
    criterion: dict[str, list[float]]
    """{test label: criterion at each draw}."""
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


def score_references(problem: DesignProblem, limits: SignalLimits, info_fn) -> dict[str, ScoredReference]:
    """Each family's best setting on the criterion, with its prediction."""
    out = {}
    for family, refs in reference_signals(limits).items():
        preds = [predict(problem, r.x, r.fc, info_fn=info_fn) for r in refs]
        finite = [i for i, p in enumerate(preds) if np.isfinite(p.criterion)]
        if not finite:
            continue
        best = min(finite, key=lambda i: preds[i].criterion)
        out[family] = ScoredReference(refs[best], preds[best],
                                      tuple((r.setting, p.criterion) for r, p in zip(refs, preds)))
    return out


def screen_random_starts(problem: DesignProblem, signals: DesignSignals, settings: DescentSettings,
                         info_fn) -> list[tuple[str, np.ndarray, np.ndarray, float]]:
    """``settings.screen`` random draws, alternately band-limited noise
    (`DesignSignals.random_coefficients`, scale ``settings.start_scale``) and squashed
    tones (`DesignSignals.tone_coefficients`), seed ``settings.seed``, scored on the
    criterion by forward mode alone, best first: (label, coefficients, zero offset,
    criterion). The draws' criteria spread over several units at 260 ms
    (`DescentSettings.screen`) and a gradient costs ~25 forward evaluations, so the
    descent starts from the best draws."""
    rng = np.random.default_rng(settings.seed)
    zero = np.zeros((2, len(problem.times)))
    scored = []
    for k in range(settings.screen):
        kind = "noise" if k % 2 == 0 else "tones"
        c = signals.random_coefficients(rng, settings.start_scale) if kind == "noise" else signals.tone_coefficients(rng)
        x, fc = (np.asarray(a) for a in signals.signals(c))
        crit = predict(problem, x, fc, info_fn=info_fn).criterion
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


def robustness(problem: DesignProblem, tests: dict[str, tuple[np.ndarray, np.ndarray]], cov: Covariance,
               n_draws: int, info_fn, *, seed: int = 0) -> Robustness:
    """Criterion and largest relative stderr of each test at ``n_draws`` parameter sets
    drawn from the prior's covariance (the same draws for every test)."""
    draws = sample_params(problem.prior, cov, n_draws, seed=seed)
    crit: dict[str, list[float]] = {k: [] for k in tests}
    worst: dict[str, list[float]] = {k: [] for k in tests}
    for i in range(n_draws):
        p_i = member(draws, i)
        u_i = np.array([float(problem.transforms[n].to_coord(float(getattr(p_i, n)))) for n in problem.free])
        local = dataclasses.replace(problem, prior=p_i)
        for label, (x, fc) in tests.items():
            pred = predict(local, x, fc, info_fn=info_fn, u=u_i)
            crit[label].append(pred.criterion)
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
    say("scoring the reference excitations (step+sine, chirp, PRBS, multisine sweeps) ...")
    refs = score_references(problem, limits, info_fn)
    for fam, r in refs.items():
        say(f"reference {r.reference.label}: criterion {r.prediction.criterion:.4g}, largest rel. stderr "
            f"{100 * r.prediction.worst_rel_stderr[1]:.3g} % ({r.prediction.worst_rel_stderr[0]})")
    signals = DesignSignals.build(limits)
    ranked = sorted(refs.values(), key=lambda r: r.prediction.criterion)
    n_warm = settings.starts if settings.warm_starts is None else min(settings.warm_starts, settings.starts)
    warm = [(r.reference.label, signals.offset_of(r.reference)) for r in ranked[:n_warm]]
    if warm:
        say(f"warm starts: the best references ({', '.join(r.reference.family for r in ranked[:n_warm])}) ...")
    if settings.screen > 0 and len(warm) < settings.starts:
        say(f"screening {settings.screen} random starts on the criterion (forward mode only) ...")
        screened = screen_random_starts(problem, signals, settings, info_fn)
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
    design = design_signals(problem, signals, settings, warm=warm, executor=executor, on_iteration=on_iteration,
                            progress=say, value_and_grad=value_and_grad)
    pred = predict(problem, design.x, design.fc, info_fn=info_fn)
    rob = None
    if covariance is not None and robustness_draws > 0:
        say(f"robustness: the criterion at {robustness_draws} parameter sets drawn from the prior's covariance ...")
        tests = {"design": (design.x, design.fc)}
        tests.update({r.reference.label: (r.reference.x, r.reference.fc) for r in refs.values()})
        rob = robustness(problem, tests, covariance, robustness_draws, info_fn, seed=settings.seed)
    return DesignStudy(problem, limits, design, pred, refs, rob, settings.dt)


