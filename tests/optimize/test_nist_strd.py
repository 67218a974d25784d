"""Levenberg-Marquardt on the 27 NIST StRD nonlinear regression problems (issue 23),
from both certified starts, on exact Jacobians (`jax.jacfwd`), the residuals divided by
the certified residual SD so that the optimiser's standard errors are the certified ones.

* default stopping tolerances: every parameter within 0.1 certified SD (or >= 8 correct
  digits: Lanczos1's SDs are at round-off), status "converged";
* `Tolerances.precise()`: >= 6 correct digits on every parameter (the StRD's log relative
  error) and the certified residual sum of squares;
* a result not at the certified optimum never carries the status "converged".

Both are the optimiser's own settings, unchanged: ``Tolerances()`` (the fit's stopping
tests; no bound on a step, 1000 iterations) and ``Tolerances.precise()``. The fit runs the
same tests with a bound on the step for its log coordinates and a smaller budget
(`FIT_TOLERANCES`).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import identification.fit.optimize as optimize
from identification.fit.optimize import Tolerances, levenberg_marquardt
from nist_strd_problems import STRD_DIR, digits, load_all

pytestmark = pytest.mark.skipif(not STRD_DIR.is_dir(), reason=f"the NIST StRD files are not at {STRD_DIR}")

DEFAULT = Tolerances()
PRECISE = Tolerances.precise()

SLOW = {"Bennett5", "MGH09", "MGH10", "MGH17", "Eckerle4", "Lanczos1", "Lanczos2", "Lanczos3", "Thurber",
        "Misra1a", "Misra1b", "Nelson", "Rat43", "Roszman1"}
"""Many iterations from start 1, or slow compiles. Measured on 2 shared cores: the rest
(-m 'not slow', 79 tests) in 22 s, the whole file (163) in 84 s."""

NAMES = sorted(p.name for p in load_all()) if STRD_DIR.is_dir() else []
CASES = [pytest.param(n, k, id=f"{n}-start{k + 1}", marks=[pytest.mark.slow] if n in SLOW else [])
         for n in NAMES for k in (0, 1)]


@functools.lru_cache(maxsize=None)
def _problems():
    return {p.name: p for p in load_all()}


@functools.lru_cache(maxsize=None)
def _compiled(name):
    p = _problems()[name]
    f = lambda b: p.residuals(b) / p.residual_sd  # noqa: E731
    fj = jax.jit(lambda b: (f(b), jax.jacfwd(f)(b)))
    return lambda u, sigma: fj(u)


@functools.lru_cache(maxsize=None)
def _run(name, start, which):
    p = _problems()[name]
    tol = {"default": DEFAULT, "precise": PRECISE}[which]
    return levenberg_marquardt(None, _compiled(name), jnp.asarray(p.starts[start]), None, tol=tol)


def _sd_off(p, u):
    return np.abs(np.asarray(u) - p.certified) / p.certified_sd


def _at_optimum(p, u):
    """Within 0.1 certified SD on every parameter, or 8 correct digits."""
    return bool(np.all((_sd_off(p, u) <= 0.1) | (digits(u, p.certified) >= 8.0)))


@pytest.mark.parametrize("name,start", CASES)
def test_default_tolerances_reach_a_tenth_of_a_certified_sd(name, start):
    p, out = _problems()[name], _run(name, start, "default")
    assert _at_optimum(p, out.u), (out.status, out.message, _sd_off(p, out.u))
    assert out.status == "converged" and out.converged, out.message


@pytest.mark.parametrize("name,start", CASES)
def test_precise_tolerances_give_six_digits_and_the_certified_rss(name, start):
    p, out = _problems()[name], _run(name, start, "precise")
    d = digits(out.u, p.certified)
    assert np.all(d >= 6.0), (out.status, out.message, d)
    r = np.asarray(p.residuals(jnp.asarray(out.u)))
    # The RSS to 6 digits, or to the rounding of residuals y - f (Lanczos1's certified RSS,
    # 1.4e-25, is at the rounding of its data).
    roundoff = 4.0 * np.finfo(float).eps * np.linalg.norm(r) * np.linalg.norm(p.y)
    assert abs(r @ r - p.rss) <= 1e-6 * p.rss + roundoff, (r @ r, p.rss)
    # At round-off the decrement test may be out of reach: "stalled" is then honest.
    assert out.status in ("converged", "stalled"), out.message


@pytest.mark.parametrize("name,start", CASES)
def test_no_false_convergence(name, start):
    p = _problems()[name]
    for which in ("default", "precise"):
        out = _run(name, start, which)
        assert out.status != "converged" or _at_optimum(p, out.u), (which, out.message, _sd_off(p, out.u))


def test_a_step_onto_a_plateau_stalls_instead_of_converging(monkeypatch):
    """MINPACK's initial radius (factor 100) throws BoxBOD start 1 to b2 ~ 1e2, where
    exp(-b2 x) underflows: the Jacobian has rank 1 and the gradient is zero, far from the
    optimum (scipy's 'lm' reports success there). That must end "stalled"."""
    monkeypatch.setattr(optimize, "RADIUS_FACTOR", 100.0)
    p = _problems()["BoxBOD"]
    out = levenberg_marquardt(None, _compiled("BoxBOD"), jnp.asarray(p.starts[0]), None, tol=DEFAULT)
    assert not _at_optimum(p, out.u)
    assert out.status == "stalled" and not out.converged, out.message
