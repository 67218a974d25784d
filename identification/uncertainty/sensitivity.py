"""Trajectory sensitivity: the check that says when a trace's trajectory is chaotic at the
fitted parameters, so that no single-shooting fit can follow it (issue 35).

A trace's rows of the fit's Jacobian say how far each sample moves, in noise levels, per
unit of each free parameter's fitted coordinate. Along a trace whose dynamics forget their
past (a step settles, a forced sine repeats) they stay of one size. Where the trajectory
is chaotic they grow exponentially with time. An example is a lightly damped barrel
(small b_e) knocking at its end stops under its cos(theta) forcing (MODEL.md section 3).
A change of a parameter far below its standard error then moves the late samples by many
noise levels. The cost is rugged, and a fit from a start off the truth ends where its
steps stall, whatever the start, the shaft angle or the time budget.

`sensitivity_growth` is, per trace, the RMS norm of the rows over the free parameters in
the trace's last quarter, against its second quarter (the first quarter holds the start's
transient). Measured at the fits' ends (2026-12-24):

* data/ and phase sets P1, P6, P10, P12, P14 (converged, within 3.5 standard errors):
  0.72-1.24 on every trace. Plain fits of sets that misfit without chaos: the variant set
  (`variant_sets` seed 2, Stribeck friction and turbulent leakage that the model lacks)
  0.41-1.35, data/realistic2 1.41 and 2.16, stress set S12 1.15 and 1.25.
* Phase set P16 (truth T6, b_e 0.2 N s/m; its sine 0.2 s at 20 kHz from 2.0 rad):
  - At its truth, a change of C_d by 0.1 % moves p_bar by 0.04, 0.9 and 9 bar RMS over
    the sine's three thirds (noise 0.05 bar).
  - Halving the simulation step moves p_bar by 0.11 bar RMS.
  - Fits from MODEL.md's defaults, from its truth and with the angles given as an
    encoder column all end at the iteration cap, 8-21 standard errors off at worst.
  - The same truth and seed with both angles at 0 converge in 12 s. The sine cut to its
    first 70 ms converges (94 s), its growth 39x.

* A fit wrecked by a defect can end where the model is chaotic: data/realistic's plain fit
  (its sine recorded 25 ms late, offsets, spikes) ends at its iteration cap with its sine
  at 11.6x. Its remedied fit converges at the truth, and data/realistic2's plain fit
  (converged) grows 1.41x and 2.16x.

`GROWTH_LIMIT` (10) lies between the clean sets and P16. The sentence is given only where the
trace's residuals misfit as well (the fit did not converge, or a residual check fired on
the trace): a chaotic trace that the fit follows needs no remedy. It asks to mend the
defects that other warnings name first, since a wrecked fit can trip it.
"""

from __future__ import annotations

import math

import numpy as np

from .diagnostics import file_name

GROWTH_LIMIT = 10.0
"""A trace whose sensitivity grows by more than this from its second quarter to its last
is called chaotic (module docstring: 0.72-1.24 on clean sets, 39 or more on P16's sine)."""


def sensitivity_growth(result) -> dict[int, float]:
    """{experiment index: the RMS norm of its Jacobian rows over the free parameters in its
    last quarter, against its second quarter} of each trace of a fit whose result keeps the
    Jacobian (``FitResult.jacobian``); {} without one."""
    J = getattr(result, "jacobian", None)
    if J is None:
        return {}
    J = np.asarray(J, dtype=float)
    n_free = result.problem.n_free
    quarters: dict[int, np.ndarray] = {}
    for i, _c, rows in result.problem.blocks():
        if result.problem.experiments[i].kind == "steady" or rows.stop - rows.start < 8:
            continue
        norms2 = np.sum(J[rows, :n_free] ** 2, axis=1)
        q = np.array([float(np.mean(part)) for part in np.array_split(norms2, 4)])
        quarters[i] = quarters.get(i, np.zeros(4)) + q
    out = {}
    for i, q in quarters.items():
        out[i] = math.sqrt(q[3] / q[1]) if q[1] > 0 and np.isfinite(q).all() else math.nan
    return out


def chaos_warnings(result, misfit_files: set[str]) -> list[str]:
    """A sentence for each trace whose sensitivity grows beyond `GROWTH_LIMIT` and whose
    fit misfits: the fit did not converge, or its file is in ``misfit_files`` (those on
    which a residual check fired)."""
    out = []
    for i, g in sorted(sensitivity_growth(result).items()):
        name = file_name(result.problem.experiments[i])
        if not g > GROWTH_LIMIT or (result.converged and name not in misfit_files):
            continue
        duration = float(np.ptp(np.asarray(result.problem.experiments[i].x, dtype=float)))
        out.append(
            f"{name}: the trace's sensitivity to the parameters grows {g:.0f}x from its second quarter to its "
            f"last (the Jacobian's rows): its trajectory is chaotic at the fitted parameters, so that a change "
            f"far below a standard error moves its late samples by many noise levels, and single shooting cannot "
            f"follow it from here. Where another warning names a defect of this file (a late start, an offset, "
            f"spikes), mend that first: a fit wrecked by a defect can end where the model is chaotic. Where none "
            f"does, or the mended fit still says this, fit a shorter stretch of the trace (its first "
            f"{1e3 * duration / 3:.0f} ms, say) or record a test that the actuator damps")
    return out


__all__ = ["GROWTH_LIMIT", "chaos_warnings", "sensitivity_growth"]
