"""Residual diagnostics: the checks that say when the model does not fit (issue 13, item 4).

A correct model leaves white Gaussian residuals (measured - predicted; the simulation error is
~1e-3 sigma). `diagnose` runs four checks on every file and channel, always, and turns each
that fires into a plain sentence naming the file, the channel and the flag to try:

* **bias** -- the mean residual against its standard error (a sensor offset: ``--offsets CH``).
  The mean leaves out the outliers (below), so that spikes do not move it; the standard error
  uses the file's own spread (the fit's sigma may have absorbed the offset) and the effective
  sample size under lag-1 autocorrelation, n_eff = n (1 - r1) / (1 + r1) for r1 > 0 (AR(1));
  the p-value is Student's t with n_eff - 1 degrees of freedom (steady curves have 10-40 rows).
* **correlation** -- the lag-1 autocorrelation r1 of the residuals with a Ljung-Box test on
  h = min(10, n // 5) lags. The residuals are de-meaned first (an offset is not a correlation)
  and the outliers are set to the mean (spikes do not correlate or de-correlate them).
  Correlated residuals mean a misfit no flag fixes, and error bars optimistic by about
  sqrt((1 + r1) / (1 - r1)), the AR(1) inflation of the standard error of a mean.
* **outliers** -- the residuals beyond 5 sigma from the median (spikes: ``--loss huber``),
  sigma being the residuals' robust scale (1.4826 x median absolute deviation), not the fit's
  noise level: a maximum-likelihood sigma absorbs spikes (one 40-sigma spike in a 12-row curve
  inflates that curve's sigma 11 times), the robust scale does not. Short files, whose robust
  scale is itself uncertain, get a higher threshold: 5 + 60 / n sigma (`outlier_sigmas`), and
  none below 10 rows.
* **start** (traces only) -- a misfit concentrated at the start of a trace, as when the
  recording began after the test did and the simulation from rest misfits a transient
  (``--initial-state fit``). The first m samples, m = 8, 16, 32, ... <= n / 4, are compared
  with the rest of the trace (after the longest window): with z = (r - mean) / sd of the rest
  (its outliers left out), mean(min(z^2, 3^2)) over the window is tested as F(nu, nu_rest)
  (F, not chi-square: the rest's spread is estimated too), the degrees of freedom reduced for
  the rest's lag-1 autocorrelation rho (Satterthwaite: nu = m (1 - rho^2) / (1 + rho^2)),
  and the smallest p-value is Bonferroni-corrected over the windows. The clip at 3 keeps one
  spike in the head (it adds at most 9 to a chi-square of mean m) from passing for a
  transient; a transient of a few ms at kHz rates fills many samples beyond 3.

* **lag** (traces only; issue 26) -- the residuals against those of the prediction through
  a first-order lag of the best tau (`lag_statistic`), over the whole trace. A significant lag names ``--sensor-lag CH``, and the other checks then look at the
  residuals with the lag's regression taken out, so that the lag's misfit at a step's edge is
  not called a late start or spikes (`diagnose_channel`).

Thresholds and false alarms: each check fires when its p-value is below `ALPHA` = 1e-3 (the
outlier check: at least one residual beyond its threshold, which on clean files has about that
probability too: n x 5.7e-7 <= 1.7e-3 for traces up to 3000 samples, <= 1e-3 by construction
for short curves). A clean file-channel thus draws a false sentence with probability about
4 x 1e-3, and a fit of ~8 file-channels (4 checks each, 32 in all) about 3 % -- well inside
the 1 in 20 file-channels issue 13 allows. Measured on 1500 simulated fits of 2 steady curves
(10-40 rows) and 2 traces (500-3000 samples, 3 channels), 12 000 file-channels: 0.4 % drew a
sentence (Ljung-Box on long traces runs ~1.5 times its nominal rate; the others at or below
it). The realistic defects score far beyond the thresholds: an offset of 0.1 bar against
0.05 bar noise over 500 samples has z ~ 45, a spike of 30 sigma lies at six times the threshold.

Priority: a late start also biases and correlates the residuals (and puts many residuals
beyond 5 sigma). When the start check fires, the bias, correlation and outlier checks look
only at the second half of the trace (the ``from_sample`` entry; a start misfit of tens of ms reaches
past the start check's windows, and its tail would still correlate the residuals): they then
report only defects that persist there, their sentences say so, and the start sentence says
that the early misfit biases and correlates the residuals of the whole trace.

Remedies (`Remedies`): a check whose remedy is in force (``--offsets CH`` for the bias of CH,
a robust loss -- or robust-loss weights passed in -- for the outliers, ``--initial-state
fit`` for the start) still reports its statistic, and is listed under ``remedied``, but
issues no sentence.

Missing samples (issue 38): a channel with gaps is checked on its samples present, its lags
counted on its own grid (a channel logged on every 5th row: lag 1 is 5 rows; with gaps on
it, the autocorrelations come from the pairs of samples present, `autocorrelation`), the
start windows and n in samples present, the lag check's tau in its own sample interval. A
check with nothing to compute on (the correlation where fewer than 5 pairs of neighbouring
samples are present) is listed under ``skipped``, and the report says so.

Pure numpy (the p-values come from the regularized incomplete gamma and beta functions,
`distributions`); nothing prints.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np

from ..data.gaps import present, sample_grid
from .autocorrelation import autocorrelations, ljung_box_p, pairs_at_lag_one
from .distributions import chi2_sf, f_sf, t_two_sided_p  # noqa: F401 - re-exported
from .warning_text import SENTENCES, misfit_sentence

ALPHA = 1e-3
"""p-value below which a check fires (see the module docstring for the false-alarm rate)."""
OUTLIER_SIGMAS = 5.0
"""A residual this many sigma from the median is an outlier."""
START_CLIP = 3.0
"""The start check clips |z| here, so that one spike cannot pass for a transient."""
START_FIRST_WINDOW = 8
"""Samples in the start check's first (shortest) window; windows double up to n / 4."""
LJUNG_BOX_MAX_LAGS = 10
MIN_SAMPLES = 5
"""Fewer finite residuals than this: no statistics (None), no sentences."""
MIN_OUTLIER_SAMPLES = 10
"""Fewer residuals than this: no outlier check (see `outlier_sigmas`)."""

CHECKS = ("bias", "correlation", "outliers", "start", "lag")
FLAGS = {"bias": "--offsets {channel}", "outliers": "--loss huber", "start": "--initial-state fit",
         "lag": "--sensor-lag {channel}"}
"""The flag each check suggests (the correlation has none)."""

UNIT_LABELS = {"flow_lpm": "L/min", "y_mm": "mm", "p_bar": "bar", "e_mm": "mm"}
"""File units of the channels, as `identification.data.csv_files.CHANNEL_UNIT_LABELS` (repeated here so
this module needs numpy only; a test checks that the two agree)."""

_MAD_TO_SIGMA = 1.482602218505602
"""1 / Phi^-1(3/4): the median absolute deviation of a Gaussian times this is its sigma."""


@dataclasses.dataclass(frozen=True)
class ChannelResiduals:
    """The residuals of one channel of one file.

    ``file``: file name without folder; ``channel``: "flow_lpm" | "y_mm" | "p_bar" | "e_mm";
    ``residuals``: measured - predicted [file units]; ``sigma``: the fit's noise level of the
    channel [file units] (reported, with the mean in its units; the checks use the file's own
    spread, which misfits cannot have inflated as they inflate an estimated sigma); ``time``:
    sample times [s] of a trace, None for a steady curve (rows in file order); ``weights``:
    robust-loss weights in [0, 1] per sample, if a robust loss ran.
    """

    file: str
    channel: str
    residuals: np.ndarray
    sigma: float
    time: np.ndarray | None = None
    weights: np.ndarray | None = None
    predicted: np.ndarray | None = None
    """The fit's prediction of the column [file units] (a trace's: the lag check regresses
    the residuals on its rate of change), or None."""
    positions: np.ndarray | None = None
    """Each residual's row in the file (0 = first data row), where the channel has missing
    samples (issue 38); None: consecutive rows. The checks count lags on the channel's own
    grid (`identification.data.gaps.sample_grid`)."""


@dataclasses.dataclass(frozen=True)
class Remedies:
    """What the fit already does about each defect (its warning is then not issued)."""

    offsets: frozenset[str] = frozenset()
    """Channels given ``--offsets`` (their bias per file is fitted)."""
    loss: str = "l2"
    """"l2" | "huber" | "cauchy"."""
    initial_state: str = "rest"
    """"rest" | "fit"."""
    sensor_lags: frozenset[str] = frozenset()
    """Channels given ``--sensor-lag`` (their sensor's lag is modelled)."""
    variants_tested: tuple[str, ...] = ()
    """The mechanism variants (MODEL.md section 6) whose score test ran (`variant_tests`)."""
    variants_found: tuple[str, ...] = ()
    """Those of them found significant: a correlated misfit is then the missing mechanism's,
    and no offset, start or lag remedy is offered for it."""


@dataclasses.dataclass(frozen=True)
class Diagnostics:
    """Per file-channel statistics (``entries``, JSON-ready dicts in input order) and the
    sentences of the checks that fired without their remedy (``warnings``)."""

    entries: list[dict[str, Any]]
    warnings: list[str]

    def to_json(self) -> dict[str, Any]:
        return {"entries": self.entries, "warnings": list(self.warnings)}


# --------------------------------------------------------------------------------------
# Robust building blocks
# --------------------------------------------------------------------------------------
def robust_scale(x: np.ndarray) -> float:
    """1.4826 x the median absolute deviation from the median: sigma of a Gaussian, unmoved
    by a few spikes."""
    if x.size == 0:
        return float("nan")
    return float(_MAD_TO_SIGMA * np.median(np.abs(x - np.median(x))))


def _float(x) -> float | None:
    """A finite Python float, or None (JSON null)."""
    if x is None:
        return None
    v = float(x)
    return v if math.isfinite(v) else None


# --------------------------------------------------------------------------------------
# The checks
# --------------------------------------------------------------------------------------
def _start_statistic(z2: np.ndarray, rho: float, rest_dof: float) -> float:
    """p-value of a block of squared standard scores (in units of the rest's spread): the
    clipped sum over the block is tested as F(nu, rest_dof), nu = m (1 - rho^2) / (1 + rho^2)
    (Satterthwaite, lag-1 autocorrelation ``rho``); F, not chi-square, because the rest's
    spread is itself estimated."""
    m = z2.size
    total = float(np.sum(np.minimum(z2, START_CLIP ** 2)))
    dof = m * (1.0 - rho ** 2) / (1.0 + rho ** 2)
    return f_sf(total / m, dof, rest_dof)


def start_misfit(residuals: np.ndarray, time: np.ndarray, index: np.ndarray | None = None) -> dict[str, Any] | None:
    """The start check (module docstring) on a trace: the best window, its RMS ratio to the
    rest and the Bonferroni p-value. ``index``: the samples' places on their grid where it
    has gaps (`autocorrelation`); the windows count samples present."""
    n = residuals.size
    windows = []
    m = START_FIRST_WINDOW
    while m <= n // 4:
        windows.append(m)
        m *= 2
    if not windows:
        return None
    rest = residuals[windows[-1]:]
    inlier = np.abs(rest - np.median(rest)) <= OUTLIER_SIGMAS * robust_scale(rest)
    rest_kept = rest[inlier]
    if rest_kept.size < MIN_SAMPLES:
        return None
    loc, scale = float(np.mean(rest_kept)), float(np.std(rest_kept, ddof=1))
    if not scale > 0.0:
        return None
    rest_z = np.where(inlier, rest - loc, 0.0)
    rho = float(np.clip(autocorrelations(rest_z, 1, _tail(index, windows[-1]))[0], 0.0, 0.95))
    rest_dof = (rest_kept.size - 1) * (1.0 - rho ** 2) / (1.0 + rho ** 2)
    z2 = ((residuals - loc) / scale) ** 2
    p_windows = [_start_statistic(z2[:w], rho, rest_dof) for w in windows]
    best = int(np.argmin(p_windows))
    return {"window": windows[best], "window_s": float(time[windows[best]] - time[0]),
            "rms_ratio": float(np.sqrt(np.mean(z2[:windows[best]]))),
            "p": min(1.0, p_windows[best] * len(windows)), "rho_rest": rho}


def _lagged(t: np.ndarray, c: np.ndarray, tau: float) -> np.ndarray:
    """MODEL.md section 5's first-order lag of c (linear between samples), exact: numpy's
    twin of `ieha_jax.first_order_lag` (this module needs numpy only)."""
    x = np.diff(t) / tau
    b = -np.expm1(-x)
    a, ramp = 1.0 - b, (1.0 - b) - b / x
    m = np.empty_like(c)
    m[0] = c[0]
    for k in range(c.size - 1):
        m[k + 1] = a[k] * m[k] + b[k] * c[k + 1] + ramp[k] * (c[k + 1] - c[k])
    return m


LAG_GRID = np.geomspace(0.1, 100.0, 31)
"""Lags tried by the lag check, in sample intervals (0.1 to 100)."""


def lag_statistic(r: np.ndarray, predicted: np.ndarray, time: np.ndarray,
                  index: np.ndarray | None = None) -> dict[str, Any] | None:
    """The lag check (issue 26, item 4): the residuals (measured - predicted) are compared with
    those of the prediction passed through a first-order lag (MODEL.md section 5) of the
    best tau on `LAG_GRID`; the drop in their sum of squares (outliers left out) is tested as
    F(1, n_eff - 2), n_eff reduced by the lagged residuals' lag-1 autocorrelation. A late
    start leaves a misfit at the start only and spikes at isolated samples: no lag of the
    whole prediction removes either. On a channel with missing samples (``index``: their
    places on the grid) the prediction is taken linear between the samples present, and tau
    counts in the channel's own sample interval."""
    if r.size < 4 * START_FIRST_WINDOW:
        return None
    pred = np.asarray(predicted, dtype=float)
    meas = r + pred
    inlier = np.abs(r - np.median(r)) <= OUTLIER_SIGMAS * robust_scale(r)
    h = float(np.median(np.diff(time)))

    def ss(res):
        res = res[inlier] - np.mean(res[inlier])
        return float(res @ res)

    tried = [(ss(meas - _lagged(time, pred, g * h)), g * h) for g in LAG_GRID]
    ss1, tau = min(tried)
    ss0 = ss(r)
    left = meas - _lagged(time, pred, tau)
    kept = left[inlier] - np.mean(left[inlier])
    r1 = float(np.clip(autocorrelations(kept, 1, None if index is None else index[inlier])[0], 0.0, 0.99))
    n_eff = kept.size * (1.0 - r1) / (1.0 + r1)
    stat = (ss0 - ss1) / max(ss1 / max(kept.size - 2, 1), 1e-300) * (1.0 - r1) / (1.0 + r1)
    return {"lag_s": tau, "lag_gain": ss0 / max(ss1, 1e-300), "lag_p": f_sf(stat, 1.0, max(n_eff - 2.0, 1.0)),
            "lagged_residuals": left}


def outlier_sigmas(n: int) -> float:
    """The outlier threshold in robust sigmas for n residuals: 5 + 60 / n.

    The robust scale of a short file is itself uncertain (its relative SE is ~1.2 / sqrt(n)),
    so a fixed 5 would fire on ~3 % of clean 12-row curves; 5 + 60 / n holds the false alarms
    of clean files at or below 1e-3 from 10 rows on (the 99.9 % quantile of the largest
    |r - median| / robust scale of n Gaussian residuals is 11.5, 10.0, 9.0, 7.3, 6.2, 5.7 and
    5.0 for n = 10, 12, 15, 20, 30, 40 and 100, in 400 000 simulated files each)."""
    return OUTLIER_SIGMAS + 60.0 / n


def _segment_statistics(r: np.ndarray, index: np.ndarray | None = None) -> dict[str, Any]:
    """Bias, correlation and outlier statistics of one stretch of residuals (``index``: their
    places on their grid where it has gaps). With fewer than `MIN_SAMPLES` pairs of
    neighbouring samples (a channel with many gaps) the correlation is not measured: r1 = 0,
    no Ljung-Box p-value, and ``"correlation"`` in ``skipped``."""
    n = r.size
    med, scale_robust = float(np.median(r)), robust_scale(r)
    # Half the residuals equal (quantized data): the robust scale is 0; their spread is not.
    scale = scale_robust if scale_robust > 0 else float(np.std(r))
    threshold = outlier_sigmas(n)
    outlier = (np.abs(r - med) > threshold * scale if scale > 0 and n >= MIN_OUTLIER_SAMPLES
               else np.zeros(n, dtype=bool))
    kept = r[~outlier]
    mean = float(np.mean(kept))
    centred = np.where(outlier, 0.0, r - mean)
    lags = min(LJUNG_BOX_MAX_LAGS, n // 5)
    skipped = [] if index is None or pairs_at_lag_one(index, n) >= MIN_SAMPLES else ["correlation"]
    r1 = float(autocorrelations(centred, 1, index)[0])
    corr_p = ljung_box_p(centred, lags, index) if lags >= 1 and not skipped else float("nan")
    inflation = math.sqrt((1 + r1) / (1 - r1)) if 0.0 < r1 < 1.0 else (1.0 if r1 <= 0 else math.inf)
    n_eff = kept.size / inflation ** 2
    spread = float(np.std(kept, ddof=1)) if kept.size > 1 else float("nan")
    se = spread / math.sqrt(n_eff) if n_eff > 0 else math.inf
    if se > 0:
        z = mean / se
    else:
        z = 0.0 if mean == 0 else math.copysign(math.inf, mean)
    bias_p = t_two_sided_p(z, max(n_eff - 1.0, 1.0)) if math.isfinite(se) else 1.0
    deviations = np.abs(r - med) / scale if scale > 0 else np.zeros(n)
    return {"mean": mean, "mean_se": se, "mean_z": z, "mean_p": bias_p, "r1": r1, "lags": lags,
            "corr_p": corr_p, "error_bar_factor": inflation, "n_eff": n_eff, "scale": scale,
            "outlier_sigmas": threshold, "n_outliers": int(np.sum(outlier)),
            "max_deviation_sigma": float(np.max(deviations)) if n else float("nan"), "skipped": skipped}


# --------------------------------------------------------------------------------------
# One file-channel, all of them
# --------------------------------------------------------------------------------------
def _remedied(check: str, c: ChannelResiduals, remedies: Remedies) -> bool:
    if check == "bias":
        return c.channel in remedies.offsets
    if check == "outliers":
        return remedies.loss != "l2" or c.weights is not None
    if check == "start":
        return remedies.initial_state == "fit"
    if check == "lag":
        return c.channel in remedies.sensor_lags
    return False


def _tail(index: np.ndarray | None, begin: int) -> np.ndarray | None:
    """The grid places of the samples from ``begin`` on (None: still no gap)."""
    if index is None:
        return None
    tail = index[begin:] - index[begin] if begin < index.size else index[:0]
    return None if tail.size == 0 or tail[-1] == tail.size - 1 else tail


def _start_entry(r: np.ndarray, time: np.ndarray | None, index: np.ndarray | None) -> tuple[dict[str, Any], int]:
    """The start check's entries and the sample the other checks start from."""
    start = start_misfit(r, time, index) if time is not None else None
    if start is None:
        return {"start_window": None, "start_window_s": None, "start_rms_ratio": None, "start_p": None,
                "from_sample": 0, "from_s": 0.0}, 0
    begin = r.size // 2 if start["p"] < ALPHA else 0
    return {"start_window": start["window"], "start_window_s": start["window_s"],
            "start_rms_ratio": start["rms_ratio"], "start_p": start["p"], "from_sample": begin,
            "from_s": float(time[begin] - time[0])}, begin


def diagnose_channel(c: ChannelResiduals, remedies: Remedies = Remedies()) -> tuple[dict[str, Any], list[str]]:
    """The JSON-ready entry of one file-channel and its sentences (module docstring)."""
    r = np.asarray(c.residuals, dtype=float).ravel()
    finite = np.isfinite(r)
    time = None if c.time is None else np.asarray(c.time, dtype=float).ravel()[finite]
    # Lags count on the channel's own grid: a missing sample (or a non-finite residual) is a gap.
    rows = np.arange(r.size) if c.positions is None else np.asarray(c.positions, dtype=np.int64).ravel()
    step, index = sample_grid(rows[finite])
    r = r[finite]
    entry: dict[str, Any] = {"file": c.file, "channel": c.channel, "kind": "curve" if time is None else "trace",
                             "n": int(r.size), "sigma": _float(c.sigma), "unit": UNIT_LABELS.get(c.channel, "")}
    if c.positions is not None or not finite.all():
        entry.update(grid_step=step, grid_gaps=0 if index is None else int(index[-1] + 1 - index.size))
    if c.weights is not None:
        w = np.asarray(c.weights, dtype=float).ravel()[finite]
        entry["n_downweighted"] = int(np.sum(w < 0.5))
    if r.size < MIN_SAMPLES:
        return {**entry, "fired": [], "remedied": [], "warned": []}, []
    lag = (lag_statistic(r, np.asarray(c.predicted, dtype=float).ravel()[finite], time, index)
           if time is not None and c.predicted is not None else None)
    lag_p = lag["lag_p"] if lag is not None else None
    # A lag misfits every fast change (a step's edge: a late start's window, "spikes"): the
    # other checks look at what is left with the lag taken out.
    checked = lag["lagged_residuals"] if lag_p is not None and lag_p < ALPHA else r
    start, begin = _start_entry(checked, time, index)
    stats = _segment_statistics(checked[begin:], _tail(index, begin))
    if lag is not None:
        entry.update({k: _float(lag[k]) for k in ("lag_s", "lag_gain", "lag_p")})
    entry["n_analysed"] = int(r.size - begin)
    sigma = entry["sigma"]
    entry["mean_in_sigma"] = _float(stats["mean"] / sigma) if sigma is not None and sigma > 0 else None
    skipped = stats.pop("skipped")
    if skipped:  # a check a channel's gaps leave nothing to compute on (`_segment_statistics`)
        entry["skipped"] = skipped
    entry.update({k: (_float(v) if isinstance(v, float) else v) for k, v in {**stats, **start}.items()})
    p_values = {"bias": stats["mean_p"], "correlation": stats["corr_p"], "start": start["start_p"], "lag": lag_p}
    fired = [k for k in CHECKS if k != "outliers" and (p_values[k] is not None and p_values[k] < ALPHA)]
    if stats["n_outliers"] >= 1:
        fired.append("outliers")
    fired = [k for k in CHECKS if k in fired]
    remedied = [k for k in fired if _remedied(k, c, remedies)]
    warned = [k for k in fired if k not in remedied]
    entry.update({"fired": fired, "remedied": remedied, "warned": warned})
    entry["initial_state_fitted"] = remedies.initial_state == "fit"
    if remedies.variants_tested:  # read by the correlation sentence, not written to params.json
        sentence_entry = {**entry, "variants_tested": remedies.variants_tested,
                          "variants_found": remedies.variants_found}
    else:
        sentence_entry = entry
    if remedies.variants_found and warned:
        # The score tests name a mechanism the model lacks: a misfit biases, correlates and
        # spikes the residuals of every channel it reaches, so the remedies of an offset, a
        # late start, a lag or spikes wait until the model has it (issue 35, item 3).
        return entry, [misfit_sentence(c, {**sentence_entry, "deferred": [k for k in warned if k != "correlation"]},
                                        entry["unit"], "correlation" in warned)]
    sentences = [SENTENCES[k](c, sentence_entry, entry["unit"])
                 for k in ("lag", "start", "bias", "correlation", "outliers") if k in warned]
    return entry, sentences


def diagnose(channels: Sequence[ChannelResiduals], remedies: Remedies = Remedies()) -> Diagnostics:
    """Run the four checks (module docstring) on every file-channel.

    Returns a `Diagnostics`: one JSON-ready entry per file-channel (n, mean, its standard error
    and z, r1 and the Ljung-Box p-value, the error-bar factor, the count of outliers, the
    start statistic and its p-value, which checks fired, were remedied, were warned about) and
    the sentences for params.json "warnings" and report.md.

    Example::

        d = diagnose([ChannelResiduals("step.csv", "p_bar", r, sigma=0.05, time=t)],
                     Remedies(offsets=frozenset({"e_mm"})))
        d.warnings  # ['step.csv, p_bar: the residuals have a mean of 0.148 bar (z = 41): ...']
    """
    entries, warnings = [], []
    for c in channels:
        entry, sentences = diagnose_channel(c, remedies)
        entries.append(entry)
        warnings.extend(sentences)
    return Diagnostics(entries=entries, warnings=warnings)


# --------------------------------------------------------------------------------------
# From a fit
# --------------------------------------------------------------------------------------
def file_name(experiment) -> str:
    """The file name without folder (the experiment's name when it has no file)."""
    path = getattr(getattr(experiment, "dataset", None), "path", None)
    return str(path if path is not None else experiment.name).replace("\\", "/").rsplit("/", 1)[-1]


def fit_channels(result) -> list[ChannelResiduals]:
    """One `ChannelResiduals` per file and channel of a fit (``identification.fit.result.FitResult``),
    in `FitProblem.blocks` order.

    The result's ``residuals_si`` are prediction - measurement (offsets removed) per channel,
    SI, the channel's blocks one after the other; here they become measured - predicted in
    file units (MODEL.md section 5), with the fit's noise level of the channel in file units,
    the sample times of a trace (``Experiment.x``) and the robust weights of the block's rows
    (``result.sample_weights``, per row of the residual vector; None for l2). A channel with
    missing samples has its samples present only, with their rows (``positions``).
    """
    from ..data.csv_files import CHANNEL_UNITS

    cursor = {c: 0 for c in result.residuals_si}
    weights = None if result.sample_weights is None else np.asarray(result.sample_weights, dtype=float)
    channels = []
    for i, c, rows in result.problem.blocks():
        e = result.problem.experiments[i]
        n = rows.stop - rows.start
        unit = CHANNEL_UNITS[c]
        r_si = np.asarray(result.residuals_si[c], dtype=float)[cursor[c]:cursor[c] + n]
        cursor[c] += n
        trace = e.kind != "steady"
        keep = present(e.measured[c])  # the rows are the samples present (issue 38)
        channels.append(ChannelResiduals(
            file=file_name(e), channel=c, residuals=-r_si / unit, sigma=float(result.sigma[c]) / unit,
            time=np.asarray(e.x, dtype=float)[keep] if trace else None,
            weights=None if weights is None else weights[rows],
            predicted=(np.asarray(e.measured[c], dtype=float)[keep] + r_si) / unit if trace else None,
            positions=None if keep.all() else np.flatnonzero(keep)))
    return channels


def fit_remedies(result) -> Remedies:
    """What a fit already does about each defect: the channels with fitted offsets, its loss
    and its initial state."""
    tests = getattr(result, "variant_tests", ())
    return Remedies(offsets=frozenset(o.channel for o in result.offsets), loss=result.loss,
                    initial_state=getattr(result, "initial_state", "rest"),
                    sensor_lags=frozenset(g.channel for g in getattr(result, "sensor_lags", ())),
                    variants_tested=tuple(t.name for t in tests),
                    variants_found=tuple(t.name for t in tests if t.significant))


def fit_diagnostics(result) -> Diagnostics:
    """The four checks (module docstring) on every file and channel of a fit, quiet about the
    defects the fit remedies (`fit_channels`, `fit_remedies`).

    Example::

        d = fit_diagnostics(fit(datasets))
        d.warnings  # ['valve_step.csv, p_bar: the residuals have a mean of 0.15 bar ...']
    """
    return diagnose(fit_channels(result), fit_remedies(result))


__all__ = ["ALPHA", "CHECKS", "ChannelResiduals", "Diagnostics", "FLAGS", "Remedies", "autocorrelations", "chi2_sf",
           "diagnose", "diagnose_channel", "f_sf", "file_name", "fit_channels", "fit_diagnostics", "fit_remedies", "lag_statistic",
           "ljung_box_p", "outlier_sigmas", "robust_scale", "start_misfit", "t_two_sided_p"]
