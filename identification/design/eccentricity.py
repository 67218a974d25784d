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
more), before `check_limit` refines the largest peaks between them; measured against 256
angles in docs/design.md (experiments/design_limit_study.py)."""
LIMIT_MARGIN = 0.005
"""The margin kept inside the limit on the judged angles, as a fraction of the limit (2.4 um
at 0.48 mm), for the peaks between them; measured against 256 angles in docs/design.md."""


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
    n_grid: int = LIMIT_ANGLES
    """How many of ``angles`` are the even grid (the rest refine its largest peaks)."""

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
        return {"n_angles": int(self.n_grid), "n_refined": int(len(self.angles) - self.n_grid), "peak_abs_e_mm": 1e3 * self.peak,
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


REFINED_PEAKS = 3
"""How many of the grid's largest peaks `check_limit` refines between their neighbours."""
REFINE_LEVELS = 3


def check_limit(problem: DesignProblem, x, fc, fn, *, n_angles: int = LIMIT_ANGLES, level: float = 1.0,
                margin: float = LIMIT_MARGIN, refine: int = REFINED_PEAKS) -> LimitCheck:
    """The test's `LimitCheck` on ``n_angles`` judged angles (``fn``: `make_eccentricity_function`),
    then around the ``refine`` largest: the peak |E| is a steep function of the angle in
    places (measured at 50 ms on 256 angles: 15-61 um between neighbours 1.4 degrees apart,
    where the barrel's overshoot sets in), so each is refined by halving the spacing
    `REFINE_LEVELS` times towards its larger side (2 simulations a level)."""
    angles = list(judged_angles(n_angles))
    peaks = [_peak_at(fn, x, fc, th) for th in angles]
    h = 2.0 * np.pi / n_angles
    for i in np.argsort(peaks)[::-1][:refine]:
        best_th, best_p, step = angles[i], peaks[i], h / 2
        for _ in range(REFINE_LEVELS):
            tries = [(th, _peak_at(fn, x, fc, th)) for th in ((best_th - step) % (2 * np.pi),
                                                               (best_th + step) % (2 * np.pi))]
            angles += [t for t, _ in tries]
            peaks += [p for _, p in tries]
            th, p = max(tries, key=lambda e: e[1])
            if p > best_p:
                best_th, best_p = th, p
            step /= 2
    return LimitCheck(np.array(angles), np.array(peaks), float(problem.e_max), margin * float(problem.e_max), level,
                      n_angles)


def scale_to_limit(problem: DesignProblem, x, fc, fn, *, n_angles: int = LIMIT_ANGLES,
                   margin: float = LIMIT_MARGIN, max_rounds: int = 4) -> tuple[np.ndarray, LimitCheck]:
    """(X scaled to the largest level found that keeps the limit, its `LimitCheck`).

    The level is searched on the few angles that bind (the largest peaks of the last full
    check): bisection, sped up by the near-proportionality of the barrel's peak to X's level
    (the next level is the last times target / peak where that falls inside the bracket);
    then the whole grid is checked at it, and where another angle passes, it joins the
    binding ones and the search resumes below (``max_rounds``, then halvings). The peak is
    not proportional everywhere (measured at 260 ms: the chirp's peak passes 0.5 mm at some
    angles from ~0.5 of full level on), so the bracket, not the ratio, decides. A test
    already within is returned as it is (level 1)."""
    x = np.asarray(x, float)
    check = check_limit(problem, x, fc, fn, n_angles=n_angles, margin=margin)
    if check.within:
        return x, check
    target = check.limit - check.margin
    binding = _binding_angles(check)
    hi = 1.0
    for _ in range(max_rounds):
        level = _largest_level(fn, x, fc, binding, target, hi)
        check = check_limit(problem, level * x, fc, fn, n_angles=n_angles, level=level, margin=margin)
        if check.within:
            return level * x, check
        hi = level
        binding = sorted(set(binding) | set(_binding_angles(check)))
    level = hi
    while not check.within and level > 1e-3:
        level *= 0.5
        check = check_limit(problem, level * x, fc, fn, n_angles=n_angles, level=level, margin=margin)
    return level * x, check


def _binding_angles(check: LimitCheck, n: int = 3) -> list[float]:
    return [float(check.angles[i]) for i in np.argsort(check.peaks)[::-1][:n]]


def _largest_level(fn, x, fc, angles, target: float, hi: float, tol: float = 0.01, steps: int = 10) -> float:
    """The largest level in (0, hi) found whose peak over ``angles`` keeps ``target`` (bracketed
    search, module docstring); ``hi`` is known to pass it."""
    lo, level, peak = 0.0, hi, None
    for _ in range(steps):
        guess = level * 0.999 * target / peak if peak else hi * 0.999 * target / max(
            _peak_over(fn, x, fc, angles, hi), 1e-30)
        level = guess if lo < guess < hi else 0.5 * (lo + hi)
        peak = _peak_over(fn, x, fc, angles, level)
        if peak <= target:
            lo = level
        else:
            hi = level
        if lo > 0 and hi - lo <= tol * hi:
            break
    return lo if lo > 0 else 0.5 * hi


def _peak_over(fn, x, fc, angles, level: float) -> float:
    return max(_peak_at(fn, level * x, fc, th) for th in angles)
