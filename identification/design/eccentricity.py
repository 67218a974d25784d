"""The bench's limit on the barrel's eccentricity |E|, as a constraint (issue 39, items 1-2).

The limit (``ieha design --e-max-mm``) is the bench's: a test that drives the barrel past
it reaches the end stops, whose constants (MODEL.md section 4: k_stop, c_stop) are assumed,
not identified, so information drawn from them is not information about b_e. Every
candidate test (each reference's settings, the screened start, the descent's result) is
held to the same rule before it is compared with the others:

* the peak |E| of the test simulated at the prior parameters (MODEL.md section 3), run at
  `LIMIT_ANGLES` shaft angles at the first sample spread over the turn (a bench without an
  encoder index does not choose the angle, and the pistons' cos(theta) forcing makes E
  depend on it), must stay within the limit less a margin (`LIMIT_MARGIN`) that covers the
  peaks between the grid's angles;
* a test that passes it is scaled down in X (its spool command times a level a <= 1, which
  keeps |X| <= the limit and the band: the low-pass is linear) until it fits
  (`scale_to_limit`): for the references that is item 1's "scale each reference", for the
  design the feasibility restoration of item 2.

Numerics only; nothing prints.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ieha_jax import PiecewiseLinearInputs, simulate, substeps_for
from .information import INNER_DT, DesignProblem

LIMIT_ANGLES = 32
"""Shaft angles at the first sample on which the limit is checked (issue 39 asks 32 or
more). Measured on this grid against 256 angles (experiments/design_limit_study.py, docs/design.md): the
peak between the grid's angles exceeded the grid's largest by at most `LIMIT_MARGIN` / 2."""
LIMIT_MARGIN = 0.005
"""The margin kept inside the limit on the grid, as a fraction of the limit (2.4 um at
0.48 mm): twice the largest excess of a 256-angle peak over the 32-angle one measured on
the scaled references and the designs (docs/design.md)."""


def judged_angles(n: int = LIMIT_ANGLES) -> np.ndarray:
    """n shaft angles at the first sample [rad], evenly over the turn from 0."""
    return 2.0 * np.pi * np.arange(n) / n


@dataclasses.dataclass(frozen=True)
class LimitCheck:
    """A test's peak |E| [m] at the prior at each judged angle, against the limit [m]."""

    angles: np.ndarray
    peaks: np.ndarray
    limit: float
    margin: float
    level: float = 1.0
    """The X level the test was scaled to (1: as designed)."""

    @property
    def peak(self) -> float:
        """The largest |E| over the judged angles [m]."""
        return float(np.max(self.peaks))

    @property
    def worst_angle(self) -> float:
        return float(self.angles[int(np.argmax(self.peaks))])

    @property
    def within(self) -> bool:
        """Whether the peak keeps the margin inside the limit (so that the peaks between the
        grid's angles stay within the limit itself)."""
        return self.peak <= self.limit - self.margin

    def as_dict(self) -> dict:
        return {"n_angles": int(len(self.angles)), "peak_abs_e_mm": 1e3 * self.peak,
                "limit_mm": 1e3 * self.limit, "margin_mm": 1e3 * self.margin, "x_level": self.level,
                "worst_angle_rad": self.worst_angle, "within": self.within}


def make_eccentricity_function(problem: DesignProblem, *, dt: float = INNER_DT):
    """A compiled ``(x, fc, theta0) -> peak |E|`` [m] of the test at the prior parameters,
    run at the shaft angle theta0 [rad] (a plain simulation: ~1/5 of a forward-mode
    information evaluation; a vmap over angles was slower, measured: 32 angles 3.2 s
    against 32 x 0.057 s one after the other, 0.26 s test, 2-core machine)."""
    t = jnp.asarray(problem.times)
    n_sub = substeps_for(problem.times, dt)

    def peak(x, fc, theta0):
        inputs = PiecewiseLinearInputs.open_loop(t, x, fc, problem.omega + 0.0 * t).with_initial_angle(theta0)
        return jnp.max(jnp.abs(simulate(inputs, problem.prior, dt=dt, n_substeps=n_sub).state.E))

    return jax.jit(peak)


def _peak_at(fn, x, fc, theta0: float) -> float:
    return float(fn(jnp.asarray(x), jnp.asarray(fc), jnp.asarray(float(theta0))))


def check_limit(problem: DesignProblem, x, fc, fn, *, n_angles: int = LIMIT_ANGLES, level: float = 1.0,
                margin: float = LIMIT_MARGIN) -> LimitCheck:
    """The test's `LimitCheck` on ``n_angles`` judged angles (``fn``: `make_eccentricity_function`)."""
    angles = judged_angles(n_angles)
    peaks = np.array([_peak_at(fn, x, fc, th) for th in angles])
    return LimitCheck(angles, peaks, float(problem.e_max), margin * float(problem.e_max), level)


def scale_to_limit(problem: DesignProblem, x, fc, fn, *, n_angles: int = LIMIT_ANGLES,
                   margin: float = LIMIT_MARGIN, max_rounds: int = 4) -> tuple[np.ndarray, LimitCheck]:
    """(X scaled to the largest level found that keeps the limit, its `LimitCheck`).

    The barrel follows the spool, so its peak |E| is near proportional to X's level: the
    level is corrected by target / peak at the worst angle (a few single simulations),
    then the whole grid is checked again, whose worst angle may have moved (``max_rounds``
    such rounds, then halvings). A test already within is returned as it is (level 1)."""
    x = np.asarray(x, float)
    check = check_limit(problem, x, fc, fn, n_angles=n_angles, margin=margin)
    if check.within:
        return x, check
    target = check.limit - check.margin
    level = 1.0
    for _ in range(max_rounds):
        theta = check.worst_angle
        peak = check.peak
        for _ in range(6):
            # 0.999: aim just inside, so that the near-linear map lands on the feasible side
            level = min(1.0, level * 0.999 * target / peak)
            peak = _peak_at(fn, level * x, fc, theta)
            if peak <= target and peak > 0.99 * target:
                break
        check = check_limit(problem, level * x, fc, fn, n_angles=n_angles, level=level, margin=margin)
        if check.within:
            return level * x, check
    while not check.within and level > 1e-3:
        level *= 0.5
        check = check_limit(problem, level * x, fc, fn, n_angles=n_angles, level=level, margin=margin)
    return level * x, check
