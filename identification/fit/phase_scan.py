"""The shaft-angle starts of the fit (issue 35, item 2).

Each trace without an encoder has its shaft angle at the first sample as a nuisance
coordinate (MODEL.md section 5). The cost is periodic in the angle and has a minimum
per half-turn or so, and a Gauss-Newton step from the wrong side climbs the wrong one,
so the angle needs a first guess from around the turn.

`scanned_start` takes, for each trace, the best of `initial_state.THETA_SCAN` angles by
that trace's own log-likelihood (`likelihood`, its channels' noise profiled out; one
evaluation an angle, every trace's angle moving together, since each trace's residuals
depend on its own angle alone). The evaluations run the residuals alone
(`setup.CompiledResiduals.scan_residuals`, compiled beside the fit's program): on data/
the scan took 0.62 s instead of 2.44 s through the Jacobian's program, and the fit 3.45 s
instead of 5.61 s, against 2.38 s with the angles held at 0 (`bench_fit.py --section
phase`, one run on the 2-core host). By the weighted cost at the starting noise levels (the
scan before issue 35) phase set P10's sine at 4.40 rad got 3.93, and its first fit ran to
the iteration cap and into the multiple-shooting fallback (67 s); by its likelihood it gets
4.71, and the fit converges in 9 s.

Measured and not kept:
* interpolating between the angles tried: a trigonometric polynomial through the values
  and their slopes (from the Jacobian) placed data/'s peaks at 0.25 and 0.12 rad for a
  truth of 0, where the best angle tried is 0: a trace that the data inform peaks sharply
  (data/'s sine at MODEL.md's defaults: 9,300 log-likelihood units down 0.26 rad away);
* scanning the angles again at the parameters of a first fit in a wrong basin and fitting
  the likelier other angles as a second candidate: on phase sets P1, P2, P4 and P10 (P1
  and P4 also from 4 random starts each) no first fit was in a wrong basin, on P5 and P11
  the scan at the fit found no other peak, and on P16 the candidate ended 13.2 standard
  errors off in 395 s against 11.7 in 296 s without it.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from .initial_state import scan_angles
from .likelihood import channel_log_likelihood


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
    the same choice as at any one noise level per channel); ``r`` the compiled residuals
    (offsets removed through ``model`` where it has them); -inf where not finite."""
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


def scanned_start(setup, compiled, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u with each trace's angle at the best of `initial_state.scan_angles` by
    `trace_log_likelihoods`, at u's other coordinates and the starting noise levels;
    those angles, in ``problem.initial`` order)."""
    problem = setup.problem
    cols = theta_columns(problem)
    angles = scan_angles()
    s = setup.sigma_vector(setup.sigma_start)
    residuals = compiled.scan_residuals or compiled.residuals
    lls = []
    for a in angles:
        v = np.asarray(u, float).copy()
        v[cols] = a
        r = np.asarray(residuals(jnp.asarray(v), s))
        lls.append(trace_log_likelihoods(problem, setup.model.first_fit_model(), r))
    best = angles[np.argmax(np.array(lls), axis=0)]
    out = np.asarray(u, float).copy()
    out[cols] = best
    return out, best
