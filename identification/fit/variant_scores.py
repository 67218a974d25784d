"""Which mechanism variants do the data ask for? The score tests at a fitted model (issue 36).

Each variant of MODEL.md section 6 is section 3 exactly at its nested value (F_S = F_C,
K_t = 0, n_fill = 2), so the fit of the model without it is the null model of a test of
it. The score (Lagrange-multiplier) test needs no fit of the alternative: only the
Jacobian columns of the variant's parameters at the nested point.

With r the noise-weighted residuals at the optimum, A the Jacobian of everything the fit
fitted (its parameters and nuisance coordinates, and a column per sensor offset) and
M = I - A (A^T A)^+ A^T the projection off it, a variant direction j has the score
s = j^T M r and the variance v = j^T M j; z = s / sqrt(v) is N(0, 1) under the null
(the noise levels are the fit's estimates, so r has unit variance).

* `turbulent_leak`: K_t >= 0, a one-sided test. Leakage lowers the cost where the cost's
  slope along +K_t is negative, so the statistic is -z and p = Phi(z).
* `fill_exponent`: n_fill on both sides of 2, p = P(chi^2_1 > z^2).
* `stribeck`: at F_S = F_C the Stribeck velocity v_s vanishes from the model (MODEL.md
  section 6), so the F_S direction is a family over v_s. The statistic is the supremum of
  z(v_s)^2 over `STRIBECK_GRID`, and its p-value is Davies' bound (Davies 1987, s = 1):
  p <= P(chi^2_1 > M) + V exp(-M / 2) / sqrt(2 pi), with V the total variation of |z| over
  the grid. The bound is conservative: it errs toward "not significant".

A variant is called significant at p < `ALPHA` / m, m the number of variants tested
(Bonferroni), forward (`forward_tests`): the most significant one is taken into the
projection to first order and the others tested again. The columns come from one
compiled program: a forward derivative (`jax.jvp`) of the residuals of the model with every variant active, called once per
direction (each v_s of the grid for F_S, then K_t and n_fill: `directional`); at the nested point its
residuals are the fit's.

The tests of a finished fit are `uncertainty.variant_tests`; the first fit uses the same
directions to tell a model misfit from a wrong basin (`first_fit`, `misfit`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import jax.numpy as jnp
import numpy as np

from ieha_jax import MECHANISMS, VARIANT_PARAMS

from .directional import compile_ahead, directional_columns
from .objective import FitProblem, default_transform
from .transforms import Transform

PROGRAM_KIND = "variant_tests"
"""The key prefix of the tests' program (`directional`): the first fit's misfit test and
the finished fit's tests share it."""
ALPHA = 1e-3
"""Significance of a variant, before the correction for the number tested (issue 36)."""
STRIBECK_GRID = tuple(float(v) for v in np.geomspace(2e-3, 2e-2, 6))
"""The Stribeck velocities [m/s] over which the F_S score is taken: MODEL.md section 6's
typical range, 2-20 mm/s, in six log-spaced points (neighbours differ by 1.6x, so a
Stribeck curve between two points still correlates above 0.9 with one of them)."""
FLAG = {"stribeck": "--mechanisms stribeck", "turbulent_leak": "--mechanisms turbulent_leak",
        "fill_exponent": "--mechanisms fill_exponent"}
MEANING = {"stribeck": "breakaway (Stribeck) friction above the sliding friction near rest",
           "turbulent_leak": "a turbulent share of the internal leakage, growing as the square root of pressure",
           "fill_exponent": "a fill efficiency whose exponent in speed is not 2"}
Say = Callable[[str], None]


@dataclasses.dataclass(frozen=True)
class VariantTest:
    """The score test of one variant at the fitted (nested) model."""

    name: str
    statistic: float
    """z^2 (fill_exponent), the one-sided -z (turbulent_leak), sup z^2 (stribeck)."""
    p_value: float
    threshold: float
    """ALPHA / number of variants tested."""
    significant: bool
    direction: str
    """Which way the data pull the variant's parameter, in words."""

    def as_json(self) -> dict:
        return {"statistic": self.statistic, "p_value": self.p_value, "threshold": self.threshold,
                "significant": self.significant, "direction": self.direction}

    def sentence(self) -> str:
        return (f"the data support a mechanism the model lacks: {self.name}, {MEANING[self.name]} (score test "
                f"p = {self.p_value:.2g} < {self.threshold:.2g}; {self.direction}): try {FLAG[self.name]}")


def variants_to_test(problem: FitProblem) -> tuple[str, ...]:
    """The inactive variants that the problem's experiments inform (`stribeck` needs a
    trace: a steady curve does not move the payload)."""
    active = problem.base.mechanisms
    traces = any(e.simulation is not None for e in problem.experiments)
    return tuple(m for m in MECHANISMS if m not in active and (m != "stribeck" or traces))


def extended_problem(problem: FitProblem, variants: tuple[str, ...]) -> FitProblem:
    """The problem with ``variants`` active and their parameters after the free ones: F_S
    and n_fill in identity coordinates and K_t scaled (their nested values are ordinary
    points), v_s in log."""
    extra = tuple(n for m in variants for n in VARIANT_PARAMS[m])
    base = problem.base.replace(mechanisms=(*problem.base.mechanisms, *variants))
    kinds = {"v_s": Transform("log"), "K_t": default_transform("K_t")}
    transforms = {**problem.transforms, **{n: kinds.get(n, Transform("identity")) for n in extra}}
    return dataclasses.replace(problem, free=(*problem.free, *extra), base=base, transforms=transforms)


def directions(problem: FitProblem, ext: FitProblem, u_hat: np.ndarray, variants) -> tuple[np.ndarray, np.ndarray, list]:
    """(points, tangents, labels): one batch member per direction, at the nested point."""
    n, extra = problem.n_free, ext.free[problem.n_free:ext.n_free]
    p = problem.params_of(jnp.asarray(u_hat))
    nested = {"F_S": float(p.F_C), "v_s": math.log(STRIBECK_GRID[0]), "K_t": 0.0, "n_fill": 2.0}
    base_point = np.concatenate([u_hat[:n], [nested[k] for k in extra], u_hat[n:]])
    points, tangents, labels = [], [], []
    for m in variants:
        for name in VARIANT_PARAMS[m]:
            if name == "v_s":
                continue
            grid = STRIBECK_GRID if name == "F_S" else (None,)
            for v_s in grid:
                point = base_point.copy()
                if v_s is not None:
                    point[n + extra.index("v_s")] = math.log(v_s)
                t = np.zeros_like(point)
                t[n + extra.index(name)] = 1.0
                points.append(point)
                tangents.append(t)
                labels.append((m, v_s))
    return np.asarray(points), np.asarray(tangents), labels


def _score_directions(problem: FitProblem, u_hat):
    """(variants, extended problem, points, tangents, labels) of the inactive variants the
    files inform, at ``u_hat`` (`extended_problem`, `directions`); None where there are none."""
    variants = variants_to_test(problem)
    if not variants:
        return None
    ext = extended_problem(problem, variants)
    return (variants, ext, *directions(problem, ext, np.asarray(u_hat, dtype=float), variants))


def variant_columns(problem: FitProblem, u_hat: np.ndarray, sigma: dict[str, float], *, dt: float,
                    compile_cache: dict | None = None, timings: dict | None = None):
    """(variants, labels, r, columns): the inactive variants the files inform, and at the
    fit ``u_hat`` the noise-weighted residuals (``sigma``) with the variants' score
    directions (`directions`, `directional.directional_columns`); None where no variant
    can be tested. ``timings``: as `directional_columns`'."""
    found = _score_directions(problem, u_hat)
    if found is None:
        return None
    variants, ext, points, tangents, labels = found
    r, columns = directional_columns(ext, points, tangents, sigma, dt=dt, compile_cache=compile_cache,
                                     kind=PROGRAM_KIND, timings=timings)
    return variants, labels, r, columns


def compile_columns_ahead(problem: FitProblem, sigma: dict[str, float], *, dt: float, compile_cache: dict) -> None:
    """Start compiling the program of `variant_columns` for ``problem`` in a thread
    (`directional.compile_ahead`), into ``compile_cache``: a later `variant_columns` of the
    same problem with that cache waits for it instead of compiling. Nothing where no
    variant can be tested. Its point is the problem's start (the program depends on the
    shapes alone)."""
    found = _score_directions(problem, problem.start_coords())
    if found is not None:
        _, ext, points, tangents, _ = found
        compile_ahead(ext, points[0], tangents[0], sigma, dt=dt, compile_cache=compile_cache, kind=PROGRAM_KIND)


def _range_basis(A: np.ndarray) -> np.ndarray:
    """An orthonormal basis of A's range, by its SVD: a rank-deficient A (an undetermined
    parameter) keeps only its resolved directions."""
    U, S, _ = np.linalg.svd(A, full_matrices=False)
    return U[:, S > S[0] * 1e-12] if S.size else U


def score_z(A: np.ndarray, r: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """z = j^T M r / sqrt(j^T M j) of each column j (module docstring); M projects off A."""
    U = _range_basis(A)
    Mr = r - U @ (U.T @ r)
    MJ = columns - U @ (U.T @ columns)
    v = np.sum(MJ * MJ, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(v > 0, (MJ.T @ Mr) / np.sqrt(v), 0.0)


def davies_p(z: np.ndarray) -> float:
    """Davies' bound on P(sup z^2 > max z^2) over a grid (module docstring)."""
    m = float(np.max(z * z))
    variation = float(np.sum(np.abs(np.diff(np.abs(z)))))
    return min(1.0, math.erfc(math.sqrt(m / 2.0)) + variation * math.exp(-m / 2.0) / math.sqrt(2.0 * math.pi))


def _verdicts(z: np.ndarray, labels, threshold: float, only=None) -> list[VariantTest]:
    out = []
    for m in dict.fromkeys(name for name, _ in labels):
        if only is not None and m not in only:
            continue
        idx = [k for k, (name, _) in enumerate(labels) if name == m]
        zs = z[idx]
        if m == "stribeck":
            k = int(np.argmax(zs * zs))
            stat, p = float(zs[k] ** 2), davies_p(zs)
            # The payload's friction is in r's "prediction - measurement": a positive score
            # says more friction near rest would lower the cost.
            direction = (f"{'more' if zs[k] < 0 else 'less'} friction near rest, strongest at v_s = "
                         f"{1e3 * labels[idx[k]][1]:.3g} mm/s")
        elif m == "turbulent_leak":
            stat = float(-zs[0])
            p = 0.5 * math.erfc(stat / math.sqrt(2.0))
            direction = "more leakage at high pressure" if stat > 0 else "no more leakage (the score points to K_t < 0)"
        else:
            stat = float(zs[0] ** 2)
            p = math.erfc(abs(float(zs[0])) / math.sqrt(2.0))
            direction = f"n_fill {'above' if zs[0] < 0 else 'below'} 2"
        out.append(VariantTest(m, stat, p, threshold, p < threshold, direction))
    return out


def forward_tests(A: np.ndarray, r: np.ndarray, columns: np.ndarray, labels, threshold: float) -> list[VariantTest]:
    """The tests, forward: the most significant variant is taken in (its direction, at its
    best v_s for stribeck, joins the projection A, as if fitted to first order) and the
    others are tested again, until none left is significant. A model that lacks two
    mechanisms misfits in ways that correlate with a third's direction; tested alone, the
    third can read significant although the data need only the two (measured: a sweep set
    with stribeck and turbulent_leak called fill_exponent significant alone, issue 36)."""
    names = list(dict.fromkeys(name for name, _ in labels))
    final: dict[str, VariantTest] = {}
    while True:
        z = score_z(A, r, columns)
        tests = _verdicts(z, labels, threshold, only=[m for m in names if m not in final])
        best = min(tests, key=lambda t: t.p_value, default=None)
        if best is None or not best.significant:
            final.update({t.name: t for t in tests})
            return [final[m] for m in names]
        final[best.name] = best
        idx = [k for k, (name, _) in enumerate(labels) if name == best.name]
        k = max(idx, key=lambda i: abs(float(z[i])))  # its strongest direction (stribeck: best v_s)
        A = np.hstack([A, columns[:, k:k + 1]])




MISFIT_SHARE = 0.5
"""A first fit off the data is a model misfit, not a wrong basin, when the variants that
the score tests call significant explain at least this share of its excess misfit
(`misfit_share`). Measured at single shooting's first fit from MODEL.md's defaults, by
model-free noise levels (experiments/misfit_test.py, docs/architecture.md): 0.84-0.98 on
sets whose truth has Stribeck friction, turbulent leakage or both; 0.010 and 0.031 on the
wrong basins of clean phase sets P16 and P5, where every variant reads significant (a
residual of 100-240 noise levels correlates with any direction) yet explains little."""


@dataclasses.dataclass(frozen=True)
class Misfit:
    """What the variants' score directions explain of a fit's misfit."""

    variants: tuple[str, ...]
    """The variants called significant (forward), in the order taken."""
    share: float
    """Their first-order share of the excess weighted sum of squares, ||M r||^2 less its
    degrees of freedom (M projects off the fitted directions)."""

    @property
    def is_misfit(self) -> bool:
        return bool(self.variants) and self.share >= MISFIT_SHARE


def misfit_share(A: np.ndarray, r: np.ndarray, columns: np.ndarray, labels, threshold: float) -> Misfit:
    """The forward tests at (A, r), and the share of the excess misfit that the
    significant variants' strongest directions explain together (least squares of M r on
    their projected columns)."""
    tests = forward_tests(A, r, columns, labels, threshold)
    chosen = tuple(t.name for t in tests if t.significant)
    if not chosen:
        return Misfit((), 0.0)
    U = _range_basis(A)
    Mr = r - U @ (U.T @ r)
    MJ = columns - U @ (U.T @ columns)
    z = score_z(A, r, columns)
    idx = [max((k for k, (name, _) in enumerate(labels) if name == m), key=lambda k: abs(float(z[k])))
           for m in chosen]
    coef = np.linalg.lstsq(MJ[:, idx], Mr, rcond=None)[0]
    rest = Mr - MJ[:, idx] @ coef
    excess = float(Mr @ Mr) - (len(r) - U.shape[1])
    share = (float(Mr @ Mr) - float(rest @ rest)) / excess if excess > 0 else 0.0
    return Misfit(chosen, share)
