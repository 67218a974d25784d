"""The checks behind a held-out file's verdict (issue 37), on whitened residuals.

A held-out channel's residuals r (prediction - measurement, in noise levels sigma_c of
the fit) are, where the model is right, noise plus the prediction's error: their
covariance is C = I + g Sigma g^T, g the derivative of the prediction along the fit's
parameters (the file's own nuisance coordinates refitted: g is projected off their
columns) and Sigma their covariance. The checks run on w = C^(-1/2) r, white under the
model (`whiten`; C's low rank makes it cheap), so that a parameter error shared by every
sample is not taken for a misfit:

* **scale** -- Q = sum w^2 against the fit's noise level: Q / nu ~ F(nu, nu_fit), nu =
  N less the file's nuisance leverage on the channel, nu_fit the samples behind the fit's
  estimate of sigma_c (chi^2 where sigma_c was given); two-sided (a band too wide is
  wrong too).
* **mean** -- z = sum w / sqrt(N - |P 1|^2), P the projection on the nuisance columns;
  skipped where the file's offset on the channel was fitted (its mean is then 0).
* **correlation** -- Ljung-Box on w's h = min(10, N // 5) autocorrelations
  (`uncertainty.autocorrelation`: on the channel's own grid where it has gaps).
* **input** -- the cross-correlation of w with each input that varies (a trace's x_mm or
  yref_mm and fc_N, at lags 0..h; a steady curve's speed and pressure, at lag 0), as in
  MATLAB's ``resid``: sqrt(N) c_k ~ N(0, 1) when w is white whatever the input; the
  smallest p over the lags, Bonferroni-corrected.

The verdict of a file: "inconsistent" where any check of any of its judged channels has
p < `ALPHA` / m, m the number of checks run on the file (Bonferroni); a channel is
"inconsistent" where one of its own checks is. With a robust loss the residuals beyond
`diagnostics.outlier_sigmas` of the fit's noise level are left out of the checks (and
counted), as the fit left them out of its estimates.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..uncertainty.autocorrelation import autocorrelations, ljung_box_p, pairs_at_lag_one
from ..uncertainty.diagnostics import LJUNG_BOX_MAX_LAGS
from ..uncertainty.distributions import chi2_sf, f_sf

ALPHA = 1e-3
"""The chance that a file that the fit's model explains is called inconsistent, before the
correction for the number of checks on it (issue 37: at most 1 file in 100)."""
MIN_SAMPLES = 5
"""Below this many samples a channel is predicted but not checked."""


@dataclasses.dataclass(frozen=True)
class Check:
    """One check of one channel: its statistic, p-value and what it means in words."""

    name: str
    statistic: float
    p_value: float
    words: str
    n: int = 0
    lags: int = 0
    bound: float | None = None
    """For a cross-correlation: the |r| above which it fails at the file's per-check level
    (`with_bound`)."""

    def as_json(self) -> dict:
        out = {"statistic": self.statistic, "p_value": self.p_value}
        if self.bound is not None:
            out.update(bound=self.bound, lags=self.lags)
        return out


def normal_quantile_upper(q: float) -> float:
    """z with P(|N(0, 1)| > z) = q (bisection on erfc; no scipy at run time)."""
    lo, hi = 0.0, 40.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if math.erfc(mid / math.sqrt(2.0)) > q:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def with_bound(check: Check, threshold: float) -> Check:
    """A cross-correlation check with its bound at the per-check ``threshold`` (Bonferroni
    over its lags): |r| > z / sqrt(N) fails, as MATLAB's ``resid`` draws its bounds."""
    if not check.name.startswith("input:") or check.n < 1:
        return check
    z = normal_quantile_upper(threshold / (check.lags + 1))
    return dataclasses.replace(check, bound=z / math.sqrt(check.n))


def whiten(r: np.ndarray, B: np.ndarray) -> np.ndarray:
    """(I + B B^T)^(-1/2) r, by the SVD of B (rank k, not N)."""
    if B.size == 0:
        return r
    U, s, _ = np.linalg.svd(B, full_matrices=False)
    shrink = 1.0 - 1.0 / np.sqrt(1.0 + s * s)
    return r - U @ (shrink * (U.T @ r))


def _two_sided_normal(z: float) -> float:
    return math.erfc(abs(z) / math.sqrt(2.0))


def scale_check(w: np.ndarray, nu: float, nu_fit: float) -> Check:
    """Q / nu against F(nu, nu_fit) (chi^2 / nu where nu_fit is infinite), two-sided."""
    q = float(np.sum(w * w))
    ratio = q / nu
    upper = chi2_sf(q, nu) if not math.isfinite(nu_fit) else f_sf(ratio, nu, nu_fit)
    p = min(1.0, 2.0 * min(upper, 1.0 - upper))
    how = "larger" if ratio > 1 else "smaller"
    return Check("scale", math.sqrt(ratio), p,
                 f"the residuals are {math.sqrt(ratio):.3g} times the fit's noise level ({how}; p = {p:.2g})")


def mean_check(w: np.ndarray, var: float, sigma_file: float, unit: str) -> Check | None:
    """The mean of w against its variance under the model (None where it is ~0: an offset)."""
    if var < 0.5:
        return None
    z = float(np.sum(w)) / math.sqrt(var)
    mean = -float(np.mean(w)) * sigma_file  # measured - predicted, in file units
    return Check("mean", z, _two_sided_normal(z),
                 f"the residuals (measured - predicted) have a mean of {mean:.3g} {unit} (z = {-z:.3g})")


def correlation_check(w: np.ndarray, index: np.ndarray | None) -> Check | None:
    """Ljung-Box on w (de-meaned); None with fewer than 5 pairs of neighbours."""
    n = len(w)
    lags = min(LJUNG_BOX_MAX_LAGS, n // 5)
    if lags < 1 or pairs_at_lag_one(index, n) < 5:
        return None
    x = w - np.mean(w)
    p = ljung_box_p(x, lags, index)
    r1 = float(autocorrelations(x, 1, index)[0])
    return Check("correlation", r1, p, f"the residuals are correlated (lag-1 autocorrelation {r1:.2f}, "
                                       f"Ljung-Box p = {p:.2g} over {lags} lags)")


def input_check(w: np.ndarray, u: np.ndarray, name: str, lags: int) -> Check | None:
    """The largest cross-correlation of w with input u (w at t against u at t - k, k = 0..lags),
    Bonferroni over the lags; None for an input that does not vary."""
    n = len(w)
    x = w - np.mean(w)
    v = np.asarray(u, dtype=float) - np.mean(u)
    if n < MIN_SAMPLES or not np.std(v) > 1e-12 * max(1.0, float(np.max(np.abs(u)))):
        return None
    lags = max(0, min(lags, n // 5))
    norm = math.sqrt(float(np.sum(x * x)) * float(np.sum(v * v)))
    if norm == 0:
        return None
    c = np.array([float(np.dot(x[k:], v[:n - k])) / norm for k in range(lags + 1)])
    k = int(np.argmax(np.abs(c)))
    p = min(1.0, (lags + 1) * _two_sided_normal(c[k] * math.sqrt(n)))
    at = f" at lag {k}" if lags else ""
    return Check(f"input:{name}", float(c[k]), p,
                 f"the residuals correlate with the input {name} (r = {c[k]:.2g}{at}, p = {p:.2g})", n=n, lags=lags)


def verdicts(checks_by_channel: dict[str, list[Check]], alpha: float = ALPHA) -> tuple[dict[str, str], dict[str, str], float]:
    """({channel: verdict}, {channel: reason}, the per-check threshold alpha / m) of one file."""
    m = sum(len(v) for v in checks_by_channel.values())
    threshold = alpha / max(m, 1)
    verdict, reason = {}, {}
    for channel, checks in checks_by_channel.items():
        failed = sorted((c for c in checks if c.p_value < threshold), key=lambda c: c.p_value)
        verdict[channel] = "inconsistent" if failed else "consistent"
        reason[channel] = ("; ".join(c.words for c in failed) if failed else
                           f"all {len(checks)} checks pass at p >= {threshold:.2g} ({m} checks on the file)")
    return verdict, reason, threshold
