"""The misfit test of the first fit (`variant_scores.misfit_share`): the share of the excess
misfit that the significant variants' directions explain, on linear problems."""

from __future__ import annotations

import numpy as np

from identification.fit.variant_scores import MISFIT_SHARE, misfit_share

LABELS = [("stribeck", 2e-3), ("stribeck", 6e-3), ("turbulent_leak", None), ("fill_exponent", None)]


def _problem(seed: int = 0, n: int = 4000):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, 5))
    columns = rng.normal(size=(n, len(LABELS)))
    return rng, A, columns


def test_a_misfit_along_a_variant_is_explained_and_named():
    rng, A, columns = _problem()
    r = A @ rng.normal(size=5) - 1.0 * columns[:, 2] + rng.normal(size=len(A))  # unit noise
    m = misfit_share(A, r, columns, LABELS, 1e-3 / 3)
    assert m.variants == ("turbulent_leak",)
    assert m.share > 0.9 and m.is_misfit


def test_a_misfit_no_variant_reaches_is_not_called_a_model_misfit():
    """A structured residual far above the noise (a wrong basin's) that correlates a little
    with every variant: they read significant, yet explain less than `MISFIT_SHARE`."""
    rng, A, columns = _problem(1)
    wrong = 30.0 * np.sin(np.linspace(0.0, 40.0, len(A)))
    r = wrong + 0.02 * wrong.std() * columns.sum(axis=1) + rng.normal(size=len(A))
    m = misfit_share(A, r, columns, LABELS, 1e-3 / 3)
    assert m.variants  # significant ...
    assert m.share < MISFIT_SHARE and not m.is_misfit  # ... but not the misfit's cause


def test_no_misfit_no_variant():
    rng, A, columns = _problem(2)
    m = misfit_share(A, rng.normal(size=len(A)), columns, LABELS, 1e-3 / 3)
    assert m.variants == () and m.share == 0.0 and not m.is_misfit
