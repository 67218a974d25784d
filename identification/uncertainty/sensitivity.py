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
    encoder column all end at the iteration cap or stalled, 8-37 standard errors off at worst.
  - The same truth and seed with both angles at 0 converge in 12 s. The sine cut to its
    first 70 ms converges (94 s), its growth 39x.

* A fit wrecked by a defect can end where the model is nearly chaotic: data/realistic's
  plain fit (its sine recorded 25 ms late, offsets, spikes) ends at its iteration cap with
  its sine's quarters at 1.23x and 11.6x the second's, a late jump.
* A short step's response still building up grows as well: the odd corpus's 40-row step
  (4 ms, 0.2 shaft turns) at its fit's end, 7.5x and 24x.

A trace is called chaotic (`chaotic_traces`) where its sensitivity grows more than
`GROWTH_LIMIT` (10x) from its second quarter to its last, more than `STEP_GROWTH` (2x) from
each quarter to the next, and over at least `MIN_TURNS` (4) shaft turns: P16's sine (its
third and last quarters at 9.6x and 36x the second's, 10 turns) and none of the others.
The sentence is given only where the fit misfits the trace as well (it did not converge,
or a residual check fired on the trace): a chaotic trace that the fit follows needs no
remedy. It asks to mend the defects that other warnings name first.
"""

from __future__ import annotations

import math

import numpy as np

from .diagnostics import file_name

GROWTH_LIMIT = 10.0
"""A trace whose sensitivity grows by more than this from its second quarter to its last
is called chaotic (module docstring: 0.72-2.16 on clean and misfitting sets, 36 on P16's sine)."""
STEP_GROWTH = 2.0
"""... growing by more than this from each quarter to the next (sustained, not one late jump:
data/realistic's wrecked plain fit 1.2x then 9.4x; P16's sine 9.6x then 3.7x)."""
MIN_TURNS = 4.0
"""... over at least this many shaft turns (the barrel's cos(theta) forcing repeats once a
turn): a short step's response still building up grows too (the odd corpus's 40-row step,
0.2 turns: 7.5x then 3.2x, 24x in all); P16's sine spans 10 turns."""


def _quarters(result) -> dict[int, np.ndarray]:
    """{experiment index: the RMS norm of its Jacobian rows over the free parameters in
    each quarter of the trace, over the second quarter's}."""
    J = getattr(result, "jacobian", None)
    if J is None:
        return {}
    J = np.asarray(J, dtype=float)
    n_free = result.problem.n_free
    sums: dict[int, np.ndarray] = {}
    for i, _c, rows in result.problem.blocks():
        if result.problem.experiments[i].kind == "steady" or rows.stop - rows.start < 8:
            continue
        norms2 = np.sum(J[rows, :n_free] ** 2, axis=1)
        q = np.array([float(np.mean(part)) for part in np.array_split(norms2, 4)])
        sums[i] = sums.get(i, np.zeros(4)) + q
    with np.errstate(divide="ignore", invalid="ignore"):
        return {i: np.sqrt(q / q[1]) for i, q in sums.items()}


def sensitivity_growth(result) -> dict[int, float]:
    """{experiment index: the RMS norm of its Jacobian rows over the free parameters in its
    last quarter, against its second quarter} of each trace of a fit whose result keeps the
    Jacobian (``FitResult.jacobian``); {} without one."""
    return {i: (float(q[3]) if np.isfinite(q).all() else math.nan) for i, q in _quarters(result).items()}


def shaft_turns(experiment) -> float:
    """The shaft turns over a trace (the integral of its speed input / 2 pi); inf where its
    inputs do not say."""
    inputs = getattr(experiment, "inputs", None)
    t, omega = getattr(inputs, "t", None), getattr(inputs, "omega", None)
    if t is None or omega is None:
        return math.inf
    t, omega = np.asarray(t, dtype=float), np.broadcast_to(np.asarray(omega, dtype=float), np.shape(t))
    return float(np.sum(0.5 * (omega[1:] + omega[:-1]) * np.diff(t)) / (2.0 * math.pi))


def chaotic_traces(result) -> dict[int, float]:
    """{experiment index: growth} of the traces whose sensitivity grows beyond `GROWTH_LIMIT`,
    by more than `STEP_GROWTH` each quarter, over at least `MIN_TURNS` shaft turns."""
    out = {}
    for i, q in _quarters(result).items():
        if not np.isfinite(q).all() or not q[3] > GROWTH_LIMIT:
            continue
        sustained = q[2] > STEP_GROWTH and q[3] / q[2] > STEP_GROWTH
        if sustained and shaft_turns(result.problem.experiments[i]) >= MIN_TURNS:
            out[i] = float(q[3])
    return out


def chaos_warnings(result, misfit_files: set[str], chaotic: dict[int, float] | None = None) -> list[str]:
    """A sentence for each chaotic trace (``chaotic``, default `chaotic_traces` of the result)
    whose fit misfits: the fit did not converge, or its file is in ``misfit_files`` (those on
    which a residual check fired)."""
    out = []
    for i, g in sorted((chaotic_traces(result) if chaotic is None else chaotic).items()):
        name = file_name(result.problem.experiments[i])
        if result.converged and name not in misfit_files:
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


__all__ = ["GROWTH_LIMIT", "MIN_TURNS", "STEP_GROWTH", "chaos_warnings", "chaotic_traces", "sensitivity_growth",
           "shaft_turns"]
