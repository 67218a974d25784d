"""The shaft-angle starts of the fit (issue 35, item 2).

Each trace without an encoder has its shaft angle at the first sample as a nuisance
coordinate (MODEL.md section 5). The cost is periodic in the angle and has a minimum
per half-turn or so, and a Gauss-Newton step from the wrong side climbs the wrong one,
so the angle needs a first guess from around the turn.

* `scan`: each trace's log-likelihood (`likelihood`, its own channels, their noise
  profiled out) at `initial_state.THETA_SCAN` angles around the turn (one evaluation an angle; every
  trace's angle moves together, since each trace's residuals depend on its own angle
  alone). Its peaks are the angles better than both neighbours. The peak of a trace
  that the data inform is sharp (data/'s sine trace at MODEL.md's defaults: 9,300
  log-likelihood units down 0.26 rad from it), so no interpolation between the angles
  tried places it better than the optimiser does from the best of them.
* `scanned_start`: the best peak of each trace, and which traces are *weak*: their
  second peak is within `WEAK_GAP` log-likelihood units of the first, so the scan at
  the start's parameters (MODEL.md's defaults, possibly far from the truth) cannot pick
  their angle (a step without e_mm: the piston's force on the barrel shows only through
  the pressure and the payload).
* `alternative_start`: after the first fit, the weak traces' angles (every trace's where
  the first fit is in a wrong basin) scanned again at the fitted parameters; a trace's
  best peak away from the fitted angle, where that is within `WEAK_GAP` of it (or better),
  makes a second candidate, which the fit then fits and compares by likelihood. A weak
  trace's wrong angle cannot then drag the shared parameters unnoticed.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from .initial_state import scan_angles
from .likelihood import channel_log_likelihood

WEAK_GAP = 50.0
"""Log-likelihood units: a trace whose two best peaks are closer than this has its angle
chosen between them by fitting both (`alternative_start`)."""


@dataclasses.dataclass(frozen=True)
class TracePeaks:
    """One trace's peaks of the interpolated log-likelihood over its angle."""

    block: int
    """Index in ``problem.initial``."""
    angles: np.ndarray
    """Peak angles [rad], best first."""
    values: np.ndarray
    """The log-likelihood there."""

    @property
    def gap(self) -> float:
        """How much better the best peak is than the second (inf: one peak)."""
        return float(self.values[0] - self.values[1]) if self.values.size > 1 else math.inf

    @property
    def weak(self) -> bool:
        return self.gap < WEAK_GAP


def theta_columns(problem) -> list[int]:
    """The column of u of each block's shaft angle (in ``problem.initial`` order)."""
    out, k = [], problem.n_free
    for b in problem.initial:
        out.append(k + b.fields.index("theta"))
        k += b.size
    return out


def trace_log_likelihoods(problem, model, r: np.ndarray) -> np.ndarray:
    """The log-likelihood of each block's trace: the sum over its channels of
    `likelihood.channel_log_likelihood` with the noise profiled out (within a trace,
    the same as at any one noise level per channel); ``r`` the compiled residuals (offsets
    removed through ``model`` where it has them); -inf where not finite."""
    z = model.projected(r)[0]
    index = {b.experiment: j for j, b in enumerate(problem.initial)}
    ll = np.zeros(len(problem.initial))
    for e, _c, sl in problem.blocks():
        j = index.get(e)
        if j is None or sl.stop <= sl.start:
            continue
        ll[j] += channel_log_likelihood(z[sl], math.nan, True)
    ll[~np.isfinite(ll)] = -math.inf
    return ll


def peaks(angles, values) -> tuple[np.ndarray, np.ndarray]:
    """(the angles tried that are better than both neighbours around the circle, best
    first, and their values); ``angles`` in increasing order around the turn."""
    v = np.asarray(values, float)
    is_peak = (v >= np.roll(v, 1)) & (v >= np.roll(v, -1)) & np.isfinite(v)
    order = [i for i in np.argsort(-v) if is_peak[i]]
    if not order:  # all equal or not finite: the first finite angle
        order = [i for i in range(v.size) if np.isfinite(v[i])][:1] or [0]
    return np.asarray(angles, float)[order], v[order]


def _distance(a: float, b: float) -> float:
    return abs(math.remainder(float(a) - float(b), 2.0 * math.pi))


def scan(setup, compiled, u: np.ndarray, offsets: np.ndarray, base: np.ndarray | None = None):
    """Each block's (angles tried, log-likelihoods) with every trace's angle at ``base`` +
    each of ``offsets`` (``base``: the angles in u by default), at u's other coordinates
    and the starting noise levels."""
    problem = setup.problem
    cols = theta_columns(problem)
    base = np.asarray(u, float)[cols] if base is None else np.asarray(base, float)
    s = setup.sigma_vector(setup.sigma_start)
    tried, lls = [], []
    for d in offsets:
        v = np.asarray(u, float).copy()
        v[cols] = base + d
        r = np.asarray(compiled.residuals(jnp.asarray(v), s))
        tried.append(v[cols])
        lls.append(trace_log_likelihoods(problem, setup.model.first_fit_model(), r))
    return np.array(tried), np.array(lls)


def scanned_start(setup, compiled, u: np.ndarray) -> tuple[np.ndarray, list[TracePeaks]]:
    """u with each trace's angle at its best peak (`scan` at `initial_state.THETA_SCAN` angles from 0),
    and every trace's peaks."""
    cols = theta_columns(setup.problem)
    tried, lls = scan(setup, compiled, u, scan_angles(), base=np.zeros(len(cols)))
    found = []
    out = np.asarray(u, float).copy()
    for j in range(len(cols)):
        a, v = peaks(tried[:, j], lls[:, j])
        found.append(TracePeaks(j, a, v))
        out[cols[j]] = a[0]
    return out, found


def alternative_start(setup, compiled, u_fit: np.ndarray,
                      traces: list[int]) -> tuple[np.ndarray | None, dict[int, float]]:
    """For the blocks ``traces``, their angles scanned again at the fitted u (the fit's
    own angle and `initial_state.THETA_SCAN` - 1 more around the turn): u_fit with each
    such trace's angle at its best peak away from the fitted one where that peak is within `WEAK_GAP` of the fit's
    (or better), else None; and each block's gap (the fit's log-likelihood less the best
    other peak's)."""
    if not traces:
        return None, {}
    cols = theta_columns(setup.problem)
    tried, lls = scan(setup, compiled, u_fit, scan_angles())
    out, gaps, changed = np.asarray(u_fit, float).copy(), {}, False
    for j in traces:
        a, v = peaks(tried[:, j], lls[:, j])
        away = [(x, y) for x, y in zip(a, v) if _distance(x, u_fit[cols[j]]) > 1e-9]
        if not away:
            continue
        gaps[j] = float(lls[0, j] - away[0][1])
        if gaps[j] < WEAK_GAP:
            out[cols[j]] = away[0][0]
            changed = True
    return (out if changed else None), gaps
