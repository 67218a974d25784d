"""`validate`: how well a fitted model predicts files it was not fitted to (issue 37).

Each held-out file is predicted at the fit's parameters, held fixed. Its own nuisance
quantities (a trace's shaft angle at its first sample, its sensor offsets, its first state
with ``--initial-state fit``) are fitted on the held-out files alone, with the fit's
settings and its noise levels (`identification.fit.fit` with no parameter free). A
quantity the fit shares across files, a sensor lag, is held at the fit's value.

The 95 % prediction band of every sample (the delta method in the fit's coordinates)::

    var = sigma_c^2 (1 + g Sigma g^T + h)

with g the derivative of the noise-weighted prediction along the fit's coordinates, the
file's nuisance refitted (g projected off the nuisance columns A), Sigma the fit's
covariance and h = A (A^T A)^-1 A^T's diagonal, the nuisance's own variance (noise
units). The columns are one evaluation of the exact Jacobian of the held-out files with
the fit's parameters free, from the program a fit of them would compile
(`fit.setup.compile_residuals`): the band costs one Jacobian of the files.

Per file and channel: the fit percentage 100 (1 - |y - y_hat| / |y - mean y|) (MATLAB's
``compare``), the RMS residual over the fit's noise level, the share of samples inside
the band (``coverage_95``), the checks of `checks` and a verdict. A channel the fit has no
noise level for is predicted, its band from the parameters alone, and "not judged"; so is
every channel where the fit's covariance is not finite (a parameter undetermined).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable

import jax.numpy as jnp
import numpy as np

from ..data.csv_files import CHANNEL_UNITS
from ..data.experiments import make_experiment
from ..data.gaps import present, sample_grid
from ..fit import fit
from ..fit.objective import FitProblem, initial_sigma
from ..fit.covariance import Z95
from ..fit.optimize import FIT_TOLERANCES
from ..fit.setup import FitSetup, compile_residuals, phase_traces
from ..uncertainty.diagnostics import (UNIT_LABELS, ChannelResiduals, Remedies, diagnose_channel, file_name,
                                      outlier_sigmas)
from .checks import (ALPHA, MIN_SAMPLES, Check, correlation_check, input_check, mean_check, scale_check, verdicts,
                     whiten, with_bound)
from .source import FittedModel

STEP_FACTOR = 0.5
"""The held-out files are simulated at this fraction of the fit's step unless told: the
prediction should be MODEL.md's, not its integrator's. Measured (experiments/
validation_study.py, data/'s fit at its 5e-6 s): the one file of 100 called inconsistent,
a loaded step whose p_bar rings after a 0.2 mm step against 200 N, had a Ljung-Box p of
4.5e-5 (threshold 8.3e-5) at 5e-6 s and 0.0055 at 2.5e-6 s (the step its truth was
simulated at): the integrator's error at the fit's step correlated the residuals."""
Say = Callable[[str], None]


@dataclasses.dataclass(frozen=True)
class ChannelValidation:
    """One channel of one held-out file."""

    channel: str
    samples: int
    fit_percent: float
    rms_over_sigma: float | None
    """RMS residual over the fit's noise level; None where the fit has none for the channel."""
    coverage_95: float | None
    """The share of samples inside the 95 % band; None where the channel is not judged."""
    verdict: str
    """"consistent", "inconsistent" or "not judged"."""
    reason: str
    checks: tuple[Check, ...]
    sigma: float | None
    """The fit's noise level [file units]."""
    x: np.ndarray
    """A trace's sample times [s], or a steady curve's operating variable that varies most
    (``x_label``), at the samples present."""
    measured: np.ndarray
    predicted: np.ndarray
    """[file units]."""
    half_width: np.ndarray | None
    """1.96 standard deviations of the prediction band [file units]; None without a band."""
    excluded: int = 0
    """Samples beyond the robust loss's outlier threshold, left out of the checks."""
    x_label: str = "time [s]"
    diagnostics: dict | None = None
    """The fit's residual diagnostics of this channel (`uncertainty.diagnostics`: bias,
    correlation, outliers, late start, sensor lag), an entry of its statistics."""

    @property
    def unit(self) -> str:
        return UNIT_LABELS[self.channel]

    def as_json(self) -> dict:
        return {"samples": self.samples, "fit_percent": self.fit_percent, "rms_over_sigma": self.rms_over_sigma,
                "coverage_95": self.coverage_95, "verdict": self.verdict, "reason": self.reason,
                "sigma": self.sigma, "unit": self.unit, "checks": {c.name: c.as_json() for c in self.checks},
                "outliers_left_out": self.excluded, "diagnostics": self.diagnostics}


@dataclasses.dataclass(frozen=True)
class FileValidation:
    """One held-out file: its channels, the verdict over them and its nuisance estimates."""

    path: str
    kind: str
    channels: tuple[ChannelValidation, ...]
    verdict: str
    threshold: float
    """The per-check level, `checks.ALPHA` over the number of checks on the file."""
    n_checks: int
    nuisance: dict
    """{quantity: {"value", "stderr", "unit"}} fitted on this file."""
    hints: tuple[str, ...] = ()
    """The sentences of the fit's residual diagnostics on this file (a sensor offset, a late
    start, spikes, a lag: what to try), beside the verdict, which they do not change."""


@dataclasses.dataclass(frozen=True)
class Validation:
    files: tuple[FileValidation, ...]
    verdict: str
    """"inconsistent" where any file is; "consistent" where every judged channel is; "not
    judged" where no channel could be judged."""
    notes: tuple[str, ...]
    timings: dict
    """{"nuisance_fit_s", "band_s" (the Jacobian's directions, compile excluded), "compile_s"}."""
    alpha: float = ALPHA


def overall(verdicts_: list[str]) -> str:
    if "inconsistent" in verdicts_:
        return "inconsistent"
    return "consistent" if "consistent" in verdicts_ else "not judged"


def _needs_nuisance(experiments, model: FittedModel, offsets) -> bool:
    s = model.settings
    traces = any(e.simulation is not None for e in experiments)
    return bool(offsets) or (traces and s.initial_state == "fit") or (s.phase == "fit" and bool(phase_traces(experiments)))


def _nuisance_fit(experiments, model: FittedModel, say: Say, compile_cache):
    """(problem, nuisance coordinates, noise levels, the fit's result or None)."""
    s = model.settings
    channels = {c for e in experiments for c in e.measured}
    offsets = [c for c in s.offsets if c in channels]
    traced = {c for e in experiments if e.simulation is not None for c in e.measured}
    lags = tuple(g for g in s.sensor_lags if g.channel in traced)
    given = {c: v for c, v in model.sigma.items() if c in channels}
    if not _needs_nuisance(experiments, model, offsets):
        problem = FitProblem.build(experiments, (), model.params)
        problem = problem.with_lags(lags) if lags else problem
        return problem, np.zeros(0), {**initial_sigma(problem), **given}, None
    initial = s.initial_state if any(e.simulation is not None for e in experiments) else "rest"
    # Single shooting from the first guesses (the scanned angle, the initial-state guess from
    # the data), also with --initial-state fit, whose fits start by multiple shooting: at the
    # fit's parameters the nuisance alone is fitted. Measured (data/realistic's remedied fit,
    # a held-out pair with offsets): multiple shooting took 224 s, single shooting 38 s, the
    # same verdicts and coverage to the digit; two traces recorded 8 and 40 ms late with
    # offsets validated consistent on every channel from the same single shooting.
    result = fit(experiments, free=(), base=model.params, sigma=given, offsets=offsets, loss=s.loss,
                 loss_scale=s.loss_scale, initial_state=initial, sensor_lags=lags, phase=s.phase, dt=s.dt,
                 shooting_segment_s=0.0, progress=say, compile_cache=compile_cache)
    return result.problem, np.asarray(result.u, dtype=float), dict(result.sigma), result


def _nuisance_of(result, experiment: int) -> dict:
    out = {}
    if result is None:
        return out
    for o in result.offsets:
        if o.experiment == experiment:
            out[f"offset_{o.channel}"] = {"value": o.value, "stderr": o.stderr, "unit": UNIT_LABELS[o.channel]}
    for s in result.initial_states:
        if s.experiment == experiment and math.isfinite(s.stderr):
            out[s.name] = {"value": s.value, "stderr": s.stderr, "unit": s.unit}
    return out


def _inputs_of(e, keep: np.ndarray) -> list[tuple[str, np.ndarray, int]]:
    """(name, values at the samples present, lags) of each input of the file."""
    if e.simulation is None:
        return [(name, np.asarray(e.inputs[key], dtype=float)[keep], 0)
                for name, key in (("speed_rpm", "speed"), ("pressure_bar", "pressure"))]
    d = e.dataset
    drive = ("yref_mm", d.Y_ref) if d.closed_loop else ("x_mm", d.X)
    return [(name, np.asarray(v, dtype=float)[keep], 10) for name, v in (drive, ("fc_N", d.F_c))]


def _abscissa(e, keep: np.ndarray) -> tuple[np.ndarray, str]:
    """A trace's times; a steady curve's speed [rpm] or pressure [bar], whichever varies more
    (its rows where neither does)."""
    if e.simulation is not None:
        return np.asarray(e.x, dtype=float)[keep], "time [s]"
    candidates = [(np.asarray(e.inputs["speed"], dtype=float)[keep] * 30.0 / math.pi, "speed [rpm]"),
                  (np.asarray(e.inputs["pressure"], dtype=float)[keep] / 1e5, "pressure [bar]")]
    spread = [float(np.ptp(v)) / max(float(np.max(np.abs(v))), 1e-300) for v, _ in candidates]
    if max(spread) <= 1e-9:
        return np.asarray(e.x, dtype=float)[keep], "row"
    return candidates[int(np.argmax(spread))]


@dataclasses.dataclass(frozen=True)
class _Linearised:
    """The held-out files' residuals and what the band and the checks need, noise units."""

    r: np.ndarray
    h: np.ndarray
    """The nuisance's leverage of every row."""
    U_A: np.ndarray
    """An orthonormal basis of the nuisance columns."""
    B: np.ndarray
    """g L, L L^T = Sigma: the parameters' share of the residuals' covariance."""
    par_var: np.ndarray


def held_out_step(model: FittedModel, dt: float | None = None) -> float:
    """The step the held-out files are simulated at [s]: ``dt``, else `STEP_FACTOR` times the fit's."""
    return model.settings.dt * STEP_FACTOR if dt is None else float(dt)


def covariance_root(cov: np.ndarray) -> np.ndarray:
    """L with L L^T = cov (symmetrised, negative rounding clipped): what takes the parameters'
    covariance through a Jacobian, J L (J L)^T = J cov J^T."""
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    return V * np.sqrt(np.clip(w, 0.0, None))


def parameter_jacobian(problem, model: FittedModel, u_n, sigma, *, compile_cache, say: Say,
                       timings: dict) -> tuple[np.ndarray, np.ndarray]:
    """(r, J): the noise-weighted residuals and exact Jacobian of ``problem`` at the fit's
    parameters and the nuisance coordinates ``u_n``, the fit's parameters' columns first.

    One evaluation of the fit's own program (`fit.setup.compile_residuals`) of these files
    with the fit's parameters free: the program a fit of them would use (the program store
    keeps it). ``timings`` receives "compile_s" and "band_s" (the evaluation)."""
    ext = dataclasses.replace(problem, free=model.names, transforms=dict(model.transforms))
    setup = FitSetup(problem=ext, notes=(), sigma_given=tuple(ext.channels), sigma_start=dict(sigma), method="lm",
                     tol=FIT_TOLERANCES, tol_first=FIT_TOLERANCES, dt=model.settings.dt)
    compiled = compile_residuals(setup, compile_cache, lambda m: say(f"prediction band: {m}"))
    timings["compile_s"] = compiled.compile_s
    t0 = time.perf_counter()
    r, cols = compiled.residuals_and_jacobian(jnp.asarray(np.concatenate([model.u_hat, u_n])),
                                             setup.sigma_vector(sigma))
    r, cols = np.array(r, dtype=float), np.asarray(cols, dtype=float)
    timings["band_s"] = time.perf_counter() - t0
    return r, cols


def _linearise(problem, u_n, sigma, result, model: FittedModel, timings: dict, compile_cache, say: Say) -> _Linearised:
    r, cols = parameter_jacobian(problem, model, u_n, sigma, compile_cache=compile_cache, say=say, timings=timings)
    k = len(model.names)
    blocks = {(i, c): sl for i, c, sl in problem.blocks()}
    indicators = []
    for o in (result.offsets if result is not None else ()):
        sl = blocks[(o.experiment, o.channel)]
        r[sl] += o.value * CHANNEL_UNITS[o.channel] / sigma[o.channel]  # measured = true + offset
        col = np.zeros(len(r))
        col[sl] = 1.0
        indicators.append(col[:, None])
    A = np.hstack([cols[:, k:], *indicators])  # the nuisance columns and an indicator per offset
    U_A = A
    if A.shape[1]:
        U, S, _ = np.linalg.svd(A, full_matrices=False)
        U_A = U[:, S > S[0] * 1e-10] if S[0] > 0 else U[:, :0]
    g = cols[:, :k] - U_A @ (U_A.T @ cols[:, :k])
    B = g @ covariance_root(model.cov) if not model.undetermined else np.full((len(r), k), np.nan)
    return _Linearised(r, np.sum(U_A * U_A, axis=1), U_A, B, np.sum(B * B, axis=1))


def _channel_checks(lin: _Linearised, sl: slice, e, c: str, keep, model: FittedModel, sigma_file: float) -> tuple[list[Check], int]:
    r, B = lin.r[sl], lin.B[sl]
    w = whiten(r, B)
    n = len(w)
    excluded = np.zeros(n, dtype=bool)
    if model.settings.loss != "l2":
        excluded = np.abs(w) > outlier_sigmas(n)
        w = np.where(excluded, 0.0, w)
    nu = max(n - int(excluded.sum()) - float(np.sum(lin.h[sl])), 1.0)
    checks = [scale_check(w, nu, model.sigma_dof.get(c, math.inf))]
    # The mean's variance under the model: a fitted offset's indicator column is among the
    # nuisance columns, so that channel's mean has variance ~0 and is not checked.
    ones = np.where(excluded, 0.0, 1.0)
    var = float(np.sum(ones)) - (float(np.sum((lin.U_A[sl].T @ ones) ** 2)) if lin.U_A.size else 0.0)
    m = mean_check(w, var, sigma_file, UNIT_LABELS[c])
    if m is not None:
        checks.append(m)
    index = None
    if not keep.all():
        index = sample_grid(np.flatnonzero(keep))[1]
    corr = correlation_check(w, index)
    if corr is not None:
        checks.append(corr)
    for name, u, lags in _inputs_of(e, keep):
        x = input_check(w, u, name, lags)
        if x is not None:
            checks.append(x)
    return checks, int(excluded.sum())


def _channel(lin: _Linearised, sl: slice, e, c: str, model: FittedModel, sigma: dict, cov_note: str | None):
    """A `ChannelValidation` without its verdict (the file's decides it) and its checks."""
    unit = CHANNEL_UNITS[c]
    keep = present(e.measured[c])
    measured = np.asarray(e.measured[c], dtype=float)[keep] / unit
    r = lin.r[sl]
    predicted = measured + r * sigma[c] / unit
    spread = float(np.linalg.norm(measured - np.mean(measured)))
    fit_percent = 100.0 * (1.0 - float(np.linalg.norm(measured - predicted)) / spread) if spread > 0 else float("nan")
    x, x_label = _abscissa(e, keep)
    has_sigma = c in model.sigma
    banded = cov_note is None
    var = (1.0 if has_sigma else 0.0) + lin.par_var[sl] + lin.h[sl]
    half = Z95 * sigma[c] / unit * np.sqrt(var) if banded else None
    base = dict(channel=c, samples=int(keep.sum()), fit_percent=fit_percent, sigma=model.sigma[c] / unit if has_sigma else None,
                x=x, x_label=x_label, measured=measured, predicted=predicted, half_width=half)
    if not has_sigma:
        return ChannelValidation(**base, rms_over_sigma=None, coverage_95=None, verdict="not judged", checks=(),
                                 reason=f"the fit has no noise level for {c} (none of its files measured it): "
                                        "predicted, with a band from the parameters alone, not judged"), None
    rms = float(np.sqrt(np.mean(r * r)))
    if not banded:
        return ChannelValidation(**base, rms_over_sigma=rms, coverage_95=None, verdict="not judged", checks=(),
                                 reason=cov_note), None
    coverage = float(np.mean(np.abs(r) <= Z95 * np.sqrt(var)))
    if len(r) < MIN_SAMPLES:
        return ChannelValidation(**base, rms_over_sigma=rms, coverage_95=coverage, verdict="not judged", checks=(),
                                 reason=f"only {len(r)} samples (the checks need {MIN_SAMPLES})"), None
    checks, excluded = _channel_checks(lin, sl, e, c, keep, model, model.sigma[c] / unit)
    return ChannelValidation(**base, rms_over_sigma=rms, coverage_95=coverage, verdict="", reason="",
                             checks=tuple(checks), excluded=excluded), checks


def _diagnosed(channels: tuple[ChannelValidation, ...], e, model: FittedModel) -> tuple[tuple, tuple[str, ...]]:
    """The channels with the fit's residual diagnostics of each, and their sentences."""
    s = model.settings
    remedies = Remedies(offsets=frozenset(s.offsets), loss=s.loss, initial_state=s.initial_state,
                        sensor_lags=frozenset(g.channel for g in s.sensor_lags))
    name = file_name(e)
    out, hints = [], []
    for c in channels:
        keep = present(e.measured[c.channel])
        cr = ChannelResiduals(file=name, channel=c.channel, residuals=c.measured - c.predicted,
                              sigma=c.sigma if c.sigma is not None else float("nan"),
                              time=c.x if e.simulation is not None else None,
                              predicted=c.predicted if e.simulation is not None else None,
                              positions=None if keep.all() else np.flatnonzero(keep))
        entry, sentences = diagnose_channel(cr, remedies)
        out.append(dataclasses.replace(c, diagnostics=entry))
        hints += sentences
    return tuple(out), tuple(hints)


def validate(datasets, model: FittedModel, *, say: Say | None = None, compile_cache: dict | None = None,
             alpha: float = ALPHA, dt: float | None = None) -> Validation:
    """Predict and score held-out files (module docstring). ``datasets``: loaded files
    (`identification.data`); ``dt``: the simulation step [s] (default `STEP_FACTOR` times
    the fit's); a `ValueError` names what cannot be done with them."""
    say = say or (lambda s: None)
    model = dataclasses.replace(model, settings=dataclasses.replace(model.settings, dt=held_out_step(model, dt)))
    if not datasets:
        raise ValueError("no held-out files to validate")
    experiments = [make_experiment(d, dt=model.settings.dt) for d in datasets]
    timings: dict = {}
    t0 = time.perf_counter()
    problem, u_n, sigma, result = _nuisance_fit(experiments, model, say, compile_cache)
    timings["nuisance_fit_s"] = time.perf_counter() - t0 if result is not None else 0.0
    lin = _linearise(problem, u_n, sigma, result, model, timings, compile_cache, say)
    say(f"prediction band: one Jacobian of {len(model.names) + len(u_n)} columns in {timings['band_s']:.2f} s")
    bad = model.undetermined
    cov_note = None if not bad else (
        f"the fit's covariance is not finite ({', '.join(bad)} undetermined): no prediction band, so not judged")
    notes = [] if cov_note is None else [cov_note]
    by_file: dict[int, list] = {}
    for i, c, sl in problem.blocks():
        by_file.setdefault(i, []).append(_channel(lin, sl, problem.experiments[i], c, model, sigma, cov_note))
    files = []
    for i, entries in by_file.items():
        judged = {cv.channel: checks for cv, checks in entries if checks is not None}
        verdict, reason, threshold = verdicts(judged, alpha)
        channels = tuple(dataclasses.replace(cv, verdict=verdict[cv.channel], reason=reason[cv.channel],
                                             checks=tuple(with_bound(k, threshold) for k in cv.checks))
                         if cv.channel in judged else cv for cv, _ in entries)
        e = problem.experiments[i]
        channels, hints = _diagnosed(channels, e, model)
        files.append(FileValidation(path=str(getattr(e.dataset, "path", e.name)), kind=e.kind, channels=channels,
                                    verdict=overall([cv.verdict for cv in channels]), threshold=threshold,
                                    n_checks=sum(len(v) for v in judged.values()), nuisance=_nuisance_of(result, i),
                                    hints=hints))
    return Validation(tuple(files), overall([f.verdict for f in files]), tuple(notes), timings, alpha)
