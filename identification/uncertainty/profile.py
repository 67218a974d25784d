"""Profile likelihoods (issue 14, item 1).

The profile of a fitted coordinate u_i is the best cost with u_i held at each value and
every other coordinate re-fitted. Its rise over the optimum,
Delta(u_i) = -2 log L(profile) + 2 log L(optimum) = 2 (cost - cost_hat),
is compared with the chi^2(1) 95 % quantile (3.84): where it crosses are the ends of
the profile interval, exact where the Wald interval of the covariance is only the
quadratic approximation (Venzon & Moolgavkar 1988; Raue et al. 2009).

The walk steps out from the optimum on each side, each point warm-started from the
last (with exact Jacobians, `fit.tasks.refit_holding`), with an adaptive step: the first is
``first_step`` standard errors; then each step is scaled so that Delta would rise by
about ``target_rise`` if the profile were quadratic, within a factor 0.5-2 of the last
step and never larger than ``max_step`` in the coordinate. A side ends when Delta
exceeds the threshold (the crossing is interpolated linearly between the two points
that bracket it) or at the search bound, or after ``max_points`` points.

Verdicts (of the profile, not of the covariance):
* "identifiable": both sides cross the threshold;
* "practically non-identifiable": at least one side stays open (rises, but not enough
  within the search bounds);
* "structurally non-identifiable": the profile is flat: nowhere does it rise by more
  than ``flat_rise`` (a direction the model cannot see).

Noise levels: the profile holds them at the fit's estimates (the statistic is then
the weighted least-squares one of the Wald interval, so the two agree where the
likelihood is quadratic); with thousands of samples per channel the re-estimated
levels would move Delta by O(1/N).

Each side of each profile ("chain": a parameter and a direction) is one task of an
`engine.Executor` (`profile_fit`; `fit.tasks`: the worker rebuilds the fit's problem
and compiles it once); tests/uncertainty/test_profile_fit.py checks the coverage of
the intervals over noise seeds.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import numpy as np

from ..engine import Executor, SerialExecutor
from ..fit.objective import search_bounds
from ..fit.tasks import FitSpec, prepared, refit_holding

Progress = Callable[[str], None]

CHI2_1_95 = 3.841458820694124
"""The chi^2(1) 95 % quantile."""

VERDICTS = ("identifiable", "practically non-identifiable", "structurally non-identifiable")


@dataclasses.dataclass(frozen=True)
class ProfileSettings:
    threshold: float = CHI2_1_95
    first_step: float = 0.5
    """The first step, in standard errors of the coordinate (or of ``fallback_step``)."""
    target_rise: float = 0.6
    """Delta rise a step aims at (about 7 points to the 95 % threshold on a quadratic)."""
    max_step: float = 1.0
    """Largest step in the coordinate (log units for log-fitted parameters)."""
    fallback_step: float = 0.1
    """Step when the standard error is infinite or zero (an undetermined parameter)."""
    max_points: int = 30
    flat_rise: float = 0.05


@dataclasses.dataclass
class ProfileSide:
    """One side's walk: coordinate values, Delta, the re-fitted coordinates."""

    direction: int
    coords: list[float]
    delta: list[float]
    u: list[np.ndarray]
    crossing: float | None
    """The coordinate where Delta crosses the threshold, or None (open)."""
    reason: str
    """Why the walk ended: "crossed", "bound", "max_points", "failed"."""
    fits: int


@dataclasses.dataclass
class Profile:
    name: str
    index: int
    coords: np.ndarray
    """Sorted coordinate values of the points, the optimum included."""
    delta: np.ndarray
    ci_coords: tuple[float | None, float | None]
    identifiability: str
    sides: tuple[ProfileSide, ProfileSide]

    @property
    def fits(self) -> int:
        return sum(s.fits for s in self.sides)


RefitFn = Callable[[int, float, np.ndarray], tuple[np.ndarray, float, bool]]
"""refit(index, coordinate value, start u) -> (u with u[index] = value, cost, converged)."""


def _next_step(step: float, rise_last: float, settings: ProfileSettings) -> float:
    if rise_last > 1e-12:
        # On a quadratic, the rise per step grows with the step squared; aim at target_rise.
        scale = math.sqrt(settings.target_rise / rise_last)
    else:
        scale = 2.0
    return min(step * min(max(scale, 0.5), 2.0), settings.max_step)


def walk(refit: RefitFn, u_hat: np.ndarray, cost_hat: float, index: int, direction: int,
         se: float, bound: float, settings: ProfileSettings = ProfileSettings()) -> ProfileSide:
    """One side of a profile: from the optimum towards ``bound`` (a coordinate value)."""
    u_hat = np.asarray(u_hat, dtype=float)
    x0 = float(u_hat[index])
    first = settings.first_step * (se if (math.isfinite(se) and se > 0) else settings.fallback_step / settings.first_step)
    step = min(first, settings.max_step)
    coords, delta, us = [], [], []
    x, d_last, u_last, fits = x0, 0.0, u_hat, 0
    reason, crossing = "max_points", None
    while len(coords) < settings.max_points:
        if (bound - x) * direction <= 1e-12:
            reason = "bound"
            break
        x_new = x + direction * step
        if (bound - x_new) * direction < 0:
            x_new = bound
        u_new, cost, ok = refit(index, x_new, u_last)
        fits += 1
        d_new = 2.0 * (cost - cost_hat)
        if not (ok and math.isfinite(d_new)):
            reason = "failed"
            break
        d_new = max(d_new, 0.0)  # below the optimum only by the optimiser's tolerance
        coords.append(x_new)
        delta.append(d_new)
        us.append(np.asarray(u_new, dtype=float))
        if d_new > settings.threshold:
            frac = (settings.threshold - d_last) / (d_new - d_last) if d_new > d_last else 1.0
            crossing = x + (x_new - x) * frac
            reason = "crossed"
            break
        step = _next_step(abs(x_new - x), d_new - d_last, settings)
        x, d_last, u_last = x_new, d_new, u_new
    return ProfileSide(direction, coords, delta, us, crossing, reason, fits)


def verdict(sides: tuple[ProfileSide, ProfileSide], settings: ProfileSettings = ProfileSettings()) -> str:
    """The identifiability verdict of a profile (module docstring)."""
    rise = max([0.0] + [d for s in sides for d in s.delta])
    if rise < settings.flat_rise:
        return "structurally non-identifiable"
    if all(s.crossing is not None for s in sides):
        return "identifiable"
    return "practically non-identifiable"


def assemble(name: str, index: int, x_hat: float, sides: tuple[ProfileSide, ProfileSide],
             settings: ProfileSettings = ProfileSettings()) -> Profile:
    """The two sides of a profile as one sorted curve, with its interval and verdict."""
    lo, hi = sides if sides[0].direction < 0 else sides[::-1]
    coords = np.array(lo.coords[::-1] + [x_hat] + hi.coords)
    delta = np.array(lo.delta[::-1] + [0.0] + hi.delta)
    return Profile(name, index, coords, delta, (lo.crossing, hi.crossing), verdict(sides, settings), (lo, hi))


def profile(refit: RefitFn, u_hat: np.ndarray, cost_hat: float, index: int, se: float,
            bounds: tuple[float, float], name: str = "", settings: ProfileSettings = ProfileSettings()) -> Profile:
    """Both sides of the profile of coordinate ``index`` (in this process)."""
    sides = tuple(walk(refit, u_hat, cost_hat, index, d, se, b, settings) for d, b in zip((-1, 1), bounds))
    return assemble(name, index, float(u_hat[index]), sides, settings)


# --- profiles --------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class ChainTask:
    """One side of one parameter's profile."""

    spec: FitSpec
    name: str
    direction: int
    settings: ProfileSettings


def coordinate_bounds(transform, name: str, x_hat: float) -> tuple[float, float]:
    """`objective.search_bounds` of a parameter in its fitted coordinate, widened to
    include the optimum."""
    lo, hi = (float(transform.to_coord(v)) for v in search_bounds(name))
    lo, hi = sorted((lo, hi))
    return min(lo, x_hat), max(hi, x_hat)


def walk_chain(task: ChainTask) -> ProfileSide:
    """An executor task: the walk of one side of a profile (`profile.walk`)."""
    spec = task.spec
    p = prepared(spec)
    s = p.sigma_vector(dict(spec.sigma))
    i = spec.free.index(task.name)

    def refit(index, value, u_start):
        u, out = refit_holding(p.residuals_and_jacobian, s, u_start, {index: value}, spec.tol)
        return u, float(out.cost), out.status != "nan"

    x_hat = spec.u_hat[i]
    bounds = coordinate_bounds(p.setup.problem.transforms[task.name], task.name, x_hat)
    bound = bounds[0] if task.direction < 0 else bounds[1]
    return walk(refit, np.asarray(spec.u_hat), spec.cost_hat, i, task.direction, spec.se_u[i], bound,
                     task.settings)


def chain_tasks(spec: FitSpec, names: Sequence[str], settings: ProfileSettings) -> list[ChainTask]:
    return [ChainTask(spec, n, d, settings) for n in names for d in (-1, 1)]


def assemble_profiles(spec: FitSpec, tasks: Sequence[ChainTask], sides: Sequence[ProfileSide],
                      settings: ProfileSettings) -> dict[str, Profile]:
    by_name: dict[str, list] = {}
    for t, side in zip(tasks, sides):
        by_name.setdefault(t.name, []).append(side)
    out = {}
    for n, pair in by_name.items():
        i = spec.free.index(n)
        out[n] = assemble(n, i, spec.u_hat[i], tuple(pair), settings)
    return out


def check_names(result, names: Sequence[str] | None) -> tuple[str, ...]:
    """The parameters to profile (None or "all": every free one); `ValueError` for a name
    that is not free."""
    free = tuple(result.problem.free)
    if names is None or list(names) == ["all"]:
        return free
    bad = [n for n in names if n not in free]
    if bad:
        raise ValueError(f"cannot profile {', '.join(bad)}: not free in this fit; the free parameters are "
                         f"{', '.join(free)}")
    return tuple(dict.fromkeys(names))


def profile_fit(result, names: Sequence[str] | None = None, *, datasets: Sequence | None = None,
                executor: Executor | None = None, settings: ProfileSettings = ProfileSettings(),
                progress: Progress | None = None) -> dict[str, Profile]:
    """The profile likelihood of each named free parameter of a fit (all by default).

    Each side of each profile is one task of ``executor`` (default: serial, here); the
    noise levels are held at the fit's (module docstring). Returns {name: Profile}.
    """
    names = check_names(result, names)
    spec = FitSpec.of(result, datasets)
    tasks = chain_tasks(spec, names, settings)
    say = progress or (lambda s: None)
    ex = executor or SerialExecutor()
    say(f"profiling {', '.join(names)}: {len(tasks)} chains on {ex.name} ({ex.workers} worker(s))")
    sides = ex.map(walk_chain, tasks)
    profiles = assemble_profiles(spec, tasks, sides, settings)
    for p in profiles.values():
        say(profile_line(result, p))
    return profiles


def profile_values(result, p: Profile) -> tuple[float | None, float | None]:
    """The profile interval in parameter values (sorted; None for an open side)."""
    t = result.problem.transforms[p.name]
    ends = [None if c is None else float(t.to_value(c)) for c in p.ci_coords]
    if ends[0] is not None and ends[1] is not None:
        ends = sorted(ends)
    return ends[0], ends[1]


def profile_line(result, p: Profile) -> str:
    lo, hi = profile_values(result, p)
    f = (lambda v: "open" if v is None else f"{v:.4g}")  # noqa: E731
    return (f"profile {p.name}: [{f(lo)}, {f(hi)}], {p.identifiability} ({p.fits} fits; sides "
            f"{p.sides[0].reason}/{p.sides[1].reason})")
