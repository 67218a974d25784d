"""Parameter sets drawn from a fit's covariance (the ``covariance`` block of
``params.json``, written by `identification.report`): robust tuning and the robustness
check of an experiment design evaluate their objective over such draws.

The covariance is of the fit's coordinates u (log or logit of each free parameter,
`identification.fit.transforms`), so draws respect each parameter's domain.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ieha_jax import Params

from ..fit.transforms import Transform


@dataclasses.dataclass(frozen=True)
class Covariance:
    """The ``covariance`` block of a ``params.json`` (see `identification.fit.transforms`)."""

    names: tuple[str, ...]
    transforms: tuple[Transform, ...]
    u_hat: np.ndarray
    """The fitted coordinates of the free parameters."""
    matrix: np.ndarray
    """cov(u)."""


def read_covariance(doc: dict, base: Params) -> Covariance:
    """Validate and read the covariance of a ``params.json`` document (``ValueError`` if bad).

    ``base`` carries the fitted values (read with `params_io.read_params`); u_hat is their
    coordinates.
    """
    cov = doc.get("covariance") if isinstance(doc, dict) else None
    if not isinstance(cov, dict):
        raise ValueError("the parameter file has no \"covariance\" block (robust tuning draws "
                         "parameter sets from a fit's covariance; run ieha fit first)")
    names = cov.get("names")
    matrix = cov.get("matrix")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise ValueError("covariance.names must be a non-empty list of parameter names")
    unknown = [n for n in names if n not in base.as_dict()]
    if unknown:
        raise ValueError(f"covariance.names: unknown parameter(s) {unknown}")
    try:
        M = np.asarray(matrix, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("covariance.matrix must be a square array of numbers") from None
    k = len(names)
    if M.shape != (k, k) or not np.all(np.isfinite(M)):
        raise ValueError(f"covariance.matrix must be a finite {k} x {k} array, got shape {M.shape}")
    if not np.allclose(M, M.T, rtol=1e-6, atol=1e-12 * max(1.0, float(np.max(np.abs(M))))):
        raise ValueError("covariance.matrix must be symmetric")
    w = np.linalg.eigvalsh(0.5 * (M + M.T))
    if w.min() < -1e-8 * max(1.0, w.max()):
        raise ValueError(f"covariance.matrix must be positive semi-definite (eigenvalue {w.min():.3g})")
    tdoc = cov.get("transforms", {}) or {}
    transforms = tuple(Transform.from_json(tdoc.get(n, {"kind": "log"})) for n in names)
    u_hat = np.array([float(tr.to_coord(float(getattr(base, n)))) for n, tr in zip(names, transforms)])
    return Covariance(tuple(names), transforms, u_hat, 0.5 * (M + M.T))


def sample_params(base: Params, cov: Covariance, n: int, *, seed: int = 0) -> Params:
    """n parameter sets u ~ N(u_hat, cov), mapped back with `Transform.to_value`.

    Returns a batched `Params`: the drawn fields are arrays of shape (n,), the others keep
    ``base``'s scalars (the batch axis of `make_objective`'s `jax.vmap`).
    """
    if n < 1:
        raise ValueError(f"the number of parameter sets must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    w, V = np.linalg.eigh(cov.matrix)
    L = V * np.sqrt(np.clip(w, 0.0, None))
    u = cov.u_hat + rng.standard_normal((n, len(cov.names))) @ L.T
    changes = {name: jnp.asarray(tr.to_value(jnp.asarray(u[:, i])))
               for i, (name, tr) in enumerate(zip(cov.names, cov.transforms))}
    return base.replace(**changes)


def member(params: Params, i: int) -> Params:
    """The i-th parameter set of a batch."""
    return jax.tree_util.tree_map(lambda a: a[i] if np.ndim(a) > 0 else a, params)
