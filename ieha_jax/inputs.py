"""Input signals of the simulation (MODEL.md section 1).

An input signal has a grid of sample times ``t``. The simulation integrates from
``t[0]`` to ``t[-1]`` in segments between consecutive samples and reports the state
at these times, so ``t`` is also the output grid.

Two kinds exist:

* `PiecewiseLinearInputs`: sampled arrays, linear between samples (MODEL.md
  section 1; a CSV file's inputs). The shaft angle theta is the exact integral of
  the piecewise linear speed (piecewise quadratic), or, where a file logs it
  (``shaft_angle_deg``, an encoder: MODEL.md section 5), those samples, linear
  between them (`with_measured_angle`).
* `FunctionInputs`: a traceable function of time returning `InputValues`; the
  grid ``t`` is then only the output grid.

Whether a signal drives the open loop (X given) or the closed loop (Y_ref given)
is a static attribute, ``closed_loop``, fixed when the signal is built.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from .types import InputValues


def _shaft_angle_samples(t, omega):
    """theta at the samples: the trapezoid rule is exact for a piecewise linear speed.

    In numpy when both are numpy arrays (concrete signals, `_broadcast_samples`), else in
    jax.numpy (traced)."""
    xp = np if isinstance(t, np.ndarray) and isinstance(omega, np.ndarray) else jnp
    inc = 0.5 * (omega[1:] + omega[:-1]) * (t[1:] - t[:-1])
    return xp.concatenate([xp.zeros((1,), dtype=inc.dtype), xp.cumsum(inc)])


def _build(cls, t, X, F_c, omega, Y_ref, closed_loop: bool):
    """The dataclass from broadcast samples, theta integrated; numpy fields become JAX arrays."""
    theta = _shaft_angle_samples(t, omega)
    fields = [jnp.asarray(a) if isinstance(a, np.ndarray) else a for a in (t, X, F_c, omega, Y_ref, theta)]
    return cls(*fields, closed_loop)


@dataclasses.dataclass(frozen=True)
class PiecewiseLinearInputs:
    """Sampled inputs, linear between samples (MODEL.md section 1).

    Build with `open_loop` or `closed_loop`; arrays are SI (s, m, N, rad/s).
    """

    t: Any
    X: Any
    F_c: Any
    omega: Any
    Y_ref: Any
    theta: Any
    closed_loop: bool = False
    measured_angle: bool = False
    """Static: theta holds an encoder's samples (MODEL.md section 5), linear between
    them, instead of the integral of omega (piecewise quadratic)."""

    @classmethod
    def open_loop(cls, t, X, F_c, omega) -> "PiecewiseLinearInputs":
        """Open-loop inputs: spool position X(t) [m], force F_c(t) [N], speed omega(t) [rad/s]."""
        t, X, F_c, omega = _broadcast_samples(t, X=X, F_c=F_c, omega=omega)
        return _build(cls, t, X, F_c, omega, _zeros_like(t), False)

    @classmethod
    def closed_loop(cls, t, Y_ref, F_c, omega) -> "PiecewiseLinearInputs":  # noqa: F811
        """Closed-loop inputs: reference Y_ref(t) [m], force F_c(t) [N], speed omega(t) [rad/s]."""
        t, Y_ref, F_c, omega = _broadcast_samples(t, Y_ref=Y_ref, F_c=F_c, omega=omega)
        return _build(cls, t, _zeros_like(t), F_c, omega, Y_ref, True)

    def with_initial_angle(self, theta0) -> "PiecewiseLinearInputs":
        """The same inputs with the shaft angle at the first sample ``theta0`` [rad].

        MODEL.md section 1 counts theta from 0 at the first sample; a recording that
        starts after the test began (MODEL.md section 5) has an unknown theta(0) = theta0,
        which enters the barrel's force balance through cos(theta). ``theta0`` may be
        traced (a nuisance parameter of the file): theta is a data field, so derivatives
        with respect to it flow through the simulation.
        """
        return dataclasses.replace(self, theta=self.theta + jnp.asarray(theta0, dtype=self.theta.dtype))

    def with_speed_offset(self, offset) -> "PiecewiseLinearInputs":
        """The same inputs with ``offset`` [rad/s] added to the speed at every sample, and
        (unless an encoder gives theta) its integral offset * (t - t_0) to the shaft angle.

        A measured speed column's mean is known only to its noise over the file (3 rpm of
        white noise over 2000 samples: ~0.07 rpm), and in a trace without an encoder that
        error integrates into a drift of theta (~1e-3 rad by 0.2 s), which shifts the phase
        of the pistons' force; ``offset`` may be traced (a nuisance parameter of the file)."""
        offset = jnp.asarray(offset, dtype=self.omega.dtype)
        theta = self.theta if self.measured_angle else self.theta + offset * (self.t - self.t[0])
        return dataclasses.replace(self, omega=self.omega + offset, theta=theta)

    def with_measured_angle(self, theta) -> "PiecewiseLinearInputs":
        """The same inputs with the shaft angle theta [rad] given at every sample (an
        encoder, unwrapped; MODEL.md section 5: "theta(t) is that column (piecewise
        linear, unwrapped), not the integral of omega from 0")."""
        theta = jnp.asarray(theta, dtype=jnp.result_type(self.t))
        if theta.shape != jnp.shape(self.t):
            raise ValueError(f"the shaft angle has shape {theta.shape}; the sample times {jnp.shape(self.t)}")
        return dataclasses.replace(self, theta=theta, measured_angle=True)

    # --- what the simulation uses ---------------------------------------------
    def segments(self):
        """Per-segment data (leading axis: segment), the ``xs`` of the outer scan."""
        lo = self._values_at_index(slice(None, -1))
        hi = self._values_at_index(slice(1, None))
        # The weight of theta's quadratic term (`segment_at`): a numpy constant of the
        # static flag, so that signals of both kinds share one loop (`simulate_sequence`).
        quadratic = np.full(np.shape(self.t)[0] - 1, 0.0 if self.measured_angle else 1.0,
                            dtype=jnp.result_type(self.t))  # float32 signals stay float32
        return {"t0": self.t[:-1], "h": self.t[1:] - self.t[:-1], "lo": lo, "hi": hi, "theta_quadratic": quadratic}

    @staticmethod
    def segment_at(seg, tau) -> InputValues:
        """Input values at local time ``tau`` in [0, h] of one segment."""
        s = tau / seg["h"]
        lo, hi = seg["lo"], seg["hi"]
        lin = lambda a, b: a + s * (b - a)  # noqa: E731
        # theta: the exact integral of the linear speed over [0, tau], or (an encoder's
        # samples, weight 0) linear between them. A blend by a 0/1 weight, not a branch:
        # one loop carries both kinds, and weight 1 gives the integral bit for bit.
        q = seg["theta_quadratic"]
        integral = lo.theta + lo.omega * tau + 0.5 * (hi.omega - lo.omega) * s * tau
        theta = q * integral + (1.0 - q) * lin(lo.theta, hi.theta)
        # dY_ref: the segment's slope, constant over it (lo's entry is this segment's slope).
        return InputValues(lin(lo.X, hi.X), lin(lo.F_c, hi.F_c), lin(lo.omega, hi.omega), theta,
                           lin(lo.Y_ref, hi.Y_ref), lo.dY_ref)

    def values_at_samples(self) -> InputValues:
        """Input values at every sample time."""
        return self._values_at_index(slice(None))

    def rates_at_samples(self) -> InputValues:
        """Time derivatives of the inputs at the samples (the slope of the segment that
        starts there; the last sample takes the slope of the last segment)."""
        dt = self.t[1:] - self.t[:-1]

        def slope(a):
            d = (a[1:] - a[:-1]) / dt
            return jnp.concatenate([d, d[-1:]])

        # dY_ref is constant within each segment: its rate is 0.
        return InputValues(slope(self.X), slope(self.F_c), slope(self.omega), self.omega,
                           slope(self.Y_ref), jnp.zeros_like(self.Y_ref))

    def reference_slopes(self):
        """dY_ref/dt at the samples [m/s] (MODEL.md section 3, v1.1): the slope of the
        segment that starts at each sample, 0 at the last sample (after it). Along the
        last axis, so that a batch of signals (multiple shooting's segments, leading axis
        the segment) gets each signal's own slopes."""
        d = (self.Y_ref[..., 1:] - self.Y_ref[..., :-1]) / (self.t[..., 1:] - self.t[..., :-1])
        return jnp.concatenate([d, jnp.zeros_like(d[..., :1])], axis=-1)

    def _values_at_index(self, idx) -> InputValues:
        return InputValues(self.X[idx], self.F_c[idx], self.omega[idx], self.theta[idx], self.Y_ref[idx],
                           self.reference_slopes()[idx])


jax.tree_util.register_dataclass(
    PiecewiseLinearInputs,
    data_fields=["t", "X", "F_c", "omega", "Y_ref", "theta"],
    meta_fields=["closed_loop", "measured_angle"],
)


@dataclasses.dataclass(frozen=True)
class FunctionInputs:
    """Inputs given as a traceable function of time, reported on the grid ``t``.

    ``fn(t)`` returns an `InputValues` (with the shaft angle ``theta`` consistent with
    ``omega``: for a constant speed, theta = omega t). Use `from_functions` for the
    common case of a constant speed.
    """

    t: Any
    fn: Callable[[Any], InputValues]
    closed_loop: bool = False

    @classmethod
    def from_functions(cls, t, *, X=None, Y_ref=None, F_c=None, omega: float) -> "FunctionInputs":
        """Inputs from functions of time for X (open loop) or Y_ref (closed loop) and F_c,
        at a constant shaft speed ``omega`` [rad/s]."""
        if (X is None) == (Y_ref is None):
            raise ValueError("give exactly one of X (open loop) or Y_ref (closed loop)")
        zero = lambda tt: jnp.zeros_like(tt)  # noqa: E731
        fx = X or zero
        fy = Y_ref or zero
        ff = F_c or zero

        def fn(tt):
            tt = jnp.asarray(tt)
            # dY_ref/dt: the reference function's derivative (its slope, MODEL.md section 3).
            y_ref, dy_ref = jax.jvp(fy, (tt,), (jnp.ones_like(tt),))
            return InputValues(fx(tt), ff(tt), omega + zero(tt), omega * tt, y_ref, dy_ref)

        return cls(jnp.asarray(t), fn, Y_ref is not None)

    def segments(self):
        return {"t0": self.t[:-1], "h": self.t[1:] - self.t[:-1]}

    def segment_at(self, seg, tau) -> InputValues:
        return self.fn(seg["t0"] + tau)

    def values_at_samples(self) -> InputValues:
        return jax.vmap(self.fn)(self.t)

    def rates_at_samples(self) -> InputValues:
        return jax.vmap(lambda tt: jax.jvp(self.fn, (tt,), (jnp.ones_like(tt),))[1])(self.t)


jax.tree_util.register_dataclass(FunctionInputs, data_fields=["t"], meta_fields=["fn", "closed_loop"])


def _zeros_like(t):
    return np.zeros_like(t) if isinstance(t, np.ndarray) else jnp.zeros_like(t)


def _broadcast_samples(t, **signals):
    """The sample times and each signal broadcast to them, in JAX's default float type.

    When nothing is traced the arrays are numpy (JAX arrays turned into numpy, a copy
    from the host) and `_build` makes JAX arrays of them at the end: building the inputs
    of a file then runs no JAX operation, each of which would compile a small program
    on first use (issue 15: ~1.2 s for four files)."""
    tj = jnp.asarray(t)
    if tj.ndim != 1 or tj.shape[0] < 2:
        raise ValueError(f"the sample times must be a 1-D array of at least 2 samples, got shape {tj.shape}")
    traced = any(isinstance(v, jax.core.Tracer) for v in (t, *signals.values()))
    if traced:
        if not isinstance(tj, jax.core.Tracer) and not np.all(np.diff(np.asarray(tj)) > 0):
            raise ValueError("the sample times must be strictly increasing")
        out = [tj]
        for value in signals.values():
            out.append(jnp.broadcast_to(jnp.asarray(value, dtype=tj.dtype), tj.shape))
        return out
    tn = np.asarray(tj)
    if not np.all(np.diff(tn) > 0):
        raise ValueError("the sample times must be strictly increasing")
    out = [tn]
    for value in signals.values():
        out.append(np.broadcast_to(np.asarray(value, dtype=tn.dtype), tn.shape).copy())
    return out
