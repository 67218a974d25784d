"""Coordinates in which parameters are fitted, and the covariance format of params.json.

A fitted parameter p is represented by an unconstrained coordinate u:

* ``"log"``: p = exp(u), for positive parameters (all six unknowns of MODEL.md);
* ``"identity"``: p = u;
* ``"scaled"``: p = scale * u, for a parameter that may be 0 or change sign, of a typical
  size ``scale`` (K_t of MODEL.md section 6: its nested value 0 is an ordinary point, and
  the optimiser's step tolerances see a coordinate of order one);
* ``"logit"``: p = lo + (hi - lo) * sigmoid(u), for a parameter bounded in (lo, hi).

``params.json`` (written by ``ieha fit``) stores the covariance of the fitted
coordinates u of the free parameters::

    "covariance": {
        "names": ["C_d", "K_leak", ...],          # free parameters, this order
        "transforms": {"C_d": {"kind": "log"}, "X": {"kind": "logit", "lo": 0, "hi": 1}, ...},
        "matrix": [[...], ...]                    # cov(u), len(names) x len(names)
    }

so that parameter sets for robust studies are drawn as u ~ N(u_hat, cov) and
mapped back with `to_value`, which keeps them inside their bounds.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class Transform:
    kind: str = "log"
    lo: float | None = None
    hi: float | None = None
    scale: float | None = None
    """The typical size of a ``"scaled"`` parameter."""

    def to_value(self, u):
        """Parameter value from the fitted coordinate (works on jax and numpy arrays).

        numpy in, numpy out: outside jit every jax.numpy operation on a new shape compiles
        a small program first (issue 15: ~0.5 s of a fit's bookkeeping)."""
        if isinstance(u, jax.Array):
            return self._value(jnp, u)
        with np.errstate(over="ignore"):  # inf or the bound, silently, as jax.numpy gives
            return self._value(np, u)

    def _value(self, xp, u):
        if self.kind == "log":
            return xp.exp(u)
        if self.kind == "identity":
            return u
        if self.kind == "scaled":
            return self.scale * u
        if self.kind == "logit":
            return self.lo + (self.hi - self.lo) / (1.0 + xp.exp(-u))
        raise ValueError(f"unknown transform kind {self.kind!r}")

    def derivative(self, u) -> np.ndarray:
        """d(value)/d(coordinate) at u, in numpy (outside jit)."""
        u = np.asarray(u, dtype=float)
        with np.errstate(over="ignore"):
            return self._derivative(u)

    def _derivative(self, u) -> np.ndarray:
        if self.kind == "log":
            return np.exp(u)
        if self.kind == "identity":
            return np.ones_like(u)
        if self.kind == "scaled":
            return np.full_like(u, self.scale)
        if self.kind == "logit":
            s = 1.0 / (1.0 + np.exp(-u))
            return (self.hi - self.lo) * s * (1.0 - s)
        raise ValueError(f"unknown transform kind {self.kind!r}")

    def to_coord(self, value):
        """Fitted coordinate from the parameter value (numpy, outside jit)."""
        value = np.asarray(value, dtype=float)
        if self.kind == "log":
            if np.any(value <= 0):
                raise ValueError(f"a log-transformed parameter must be positive, got {value}")
            return np.log(value)
        if self.kind == "identity":
            return value
        if self.kind == "scaled":
            return value / self.scale
        if self.kind == "logit":
            s = (value - self.lo) / (self.hi - self.lo)
            if np.any((s <= 0) | (s >= 1)):
                raise ValueError(f"value {value} outside the bounds ({self.lo}, {self.hi})")
            return np.log(s / (1.0 - s))
        raise ValueError(f"unknown transform kind {self.kind!r}")

    def as_json(self) -> dict:
        out = {"kind": self.kind}
        if self.kind == "logit":
            out.update(lo=self.lo, hi=self.hi)
        if self.kind == "scaled":
            out.update(scale=self.scale)
        return out

    @classmethod
    def from_json(cls, doc: dict) -> "Transform":
        return cls(doc.get("kind", "log"), doc.get("lo"), doc.get("hi"), doc.get("scale"))
