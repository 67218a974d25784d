"""Motion references of a move of length D: a step, a minimum-jerk and a jerk-limited S-curve.

The reference Y_ref(t) is sampled on the scenario's grid and driven into the closed loop
as a piecewise-linear signal, whose slope is the velocity feedforward's dY_ref/dt
(MODEL.md section 3, v1.1). Each shape is a smooth function of its parameters, so that
the gains and the shape are tuned together by gradient descent (`identification.tuning.motion`):

* ``step``: Y_ref = D from t = 0 (no parameters; today's tuning scenario, slope 0);
* ``minjerk``: Y_ref = D s(t / T), s(x) = 10 x^3 - 15 x^4 + 6 x^5 on [0, 1] (the
  minimum of the integral of jerk^2, rest to rest), parameter the duration T [s]; peak
  velocity 1.875 D / T, peak jerk 60 D / T^3;
* ``scurve``: the jerk-limited (7-phase) profile with limits v_max [m/s], a_max [m/s^2],
  j_max [m/s^3], written as D times a step convolved with three normalised boxes of widths
  T1 = D / v_max, T2 = v_max / a_max, T3 = a_max / j_max:

      Y_ref(t) = D / (6 T1 T2 T3) * sum over subsets S of {1,2,3} of (-1)^|S| (t - T_S)_+^3,

  T_S the sum of the widths in S (the cubic B-spline identity). It is the classical
  S-curve when T1 >= T2 + T3 and T2 >= T3 (cruise at v_max, acceleration a_max, jerk
  j_max), and a valid smooth move in every other order; (x)_+^3 is twice continuously
  differentiable, so Y_ref is C^2 in the three limits everywhere: no branches on which
  limit is active. Its jerk is D / (T1 T2 T3) on the profile's first phase, so j_max is
  its peak jerk exactly when the limits are in the classical order.

The shape's parameters are tuned in log space (positive, relative steps): `shape_theta`
and `shape_from_theta`.
"""

from __future__ import annotations

import itertools
import math

import jax.numpy as jnp
import numpy as np

REFERENCE_KINDS = ("step", "minjerk", "scurve")
"""The reference shapes of ``ieha tune --reference``."""

SHAPE_NAMES = {"step": (), "minjerk": ("duration_s",), "scurve": ("v_max_m_s", "a_max_m_s2", "j_max_m_s3")}
"""The shape parameters of each kind, in SI units (the names say the unit)."""


def _check_kind(kind: str) -> None:
    if kind not in REFERENCE_KINDS:
        raise ValueError(f"unknown reference {kind!r}; choose one of {', '.join(REFERENCE_KINDS)}")


def scurve_widths(move, v_max, a_max, j_max):
    """The box widths (T1, T2, T3) [s] of the S-curve: D / v_max, v_max / a_max, a_max / j_max."""
    return jnp.abs(move) / v_max, v_max / a_max, a_max / j_max


def _scurve(t, move, widths):
    T1, T2, T3 = widths
    t = jnp.minimum(t, T1 + T2 + T3)  # after the end Y_ref = D exactly (the sum cancels to 6 T1 T2 T3)
    total = 0.0
    for r in range(4):
        for subset in itertools.combinations((T1, T2, T3), r):
            shift = sum(subset) if subset else 0.0
            total = total + (-1) ** r * jnp.maximum(t - shift, 0.0) ** 3
    return move * total / (6.0 * T1 * T2 * T3)


def _minjerk(t, move, duration):
    x = jnp.clip(t / duration, 0.0, 1.0)
    return move * x**3 * (10.0 + x * (-15.0 + 6.0 * x))


def reference_samples(kind: str, shape, t, move):
    """Y_ref at the sample times ``t`` [m] for a move of ``move`` [m] (signed).

    ``shape``: the SI shape parameters of ``kind`` in the order of `SHAPE_NAMES` (may be
    traced); ``kind`` is static."""
    _check_kind(kind)
    t = jnp.asarray(t)
    if kind == "step":
        return jnp.full(t.shape, move, dtype=t.dtype)
    if kind == "minjerk":
        return _minjerk(t, move, shape[0])
    return _scurve(t, move, scurve_widths(move, shape[0], shape[1], shape[2]))


def shape_theta(kind: str, shape) -> np.ndarray:
    """The tuned coordinates of a shape: the logs of its parameters."""
    _check_kind(kind)
    return np.log(np.asarray(shape, float).reshape(len(SHAPE_NAMES[kind])))


def shape_from_theta(kind: str, theta):
    """The SI shape parameters from their logs (traceable)."""
    _check_kind(kind)
    return jnp.exp(jnp.asarray(theta))


def shape_dict(kind: str, shape) -> dict:
    """``{"kind": ..., name: value, ...}`` (plain floats), as gains.json's ``reference``."""
    _check_kind(kind)
    out = {"kind": kind}
    out.update({n: float(v) for n, v in zip(SHAPE_NAMES[kind], np.asarray(shape, float).ravel())})
    return out


def reference_duration(kind: str, shape, move) -> float:
    """When the reference reaches the target [s] (0 for a step)."""
    _check_kind(kind)
    if kind == "step":
        return 0.0
    if kind == "minjerk":
        return float(shape[0])
    return float(sum(float(w) for w in scurve_widths(abs(move), *[float(s) for s in shape])))


def initial_shape(kind: str, move: float, v_top: float, jerk_max: float | None) -> np.ndarray:
    """A start for the shape's tuning: 90 % of the top speed; with a jerk limit, half of
    it as the reference's own peak jerk (the plant's jerk adds to the reference's)."""
    _check_kind(kind)
    D = abs(move)
    v = 0.9 * v_top
    j = 0.5 * jerk_max if jerk_max else 2e3
    if kind == "step":
        return np.zeros(0)
    if kind == "minjerk":
        return np.array([max(1.875 * D / v, (60.0 * D / j) ** (1.0 / 3.0))])
    a = math.sqrt(j * v)  # T2 = T3: the fastest S-curve for a jerk limit alone
    return np.array([v, a, j])


def jerk_limited_min_time(move: float, v_top: float, jerk_max: float) -> float:
    """The shortest rest-to-rest move of ``move`` [m] at a speed <= ``v_top`` [m/s] and a
    jerk <= ``jerk_max`` [m/s^3], the acceleration free [s].

    The fastest profile is the S-curve of T2 = T3 (its jerk D / (T1 T2 T3) = J): with a
    cruise (D >= 2 v_top sqrt(v_top / J)) T1 = D / v_top, T2 = T3 = sqrt(v_top / J) and
    the time D / v_top + 2 sqrt(v_top / J); without (short moves) T1 = T2 + T3 = 2 T2,
    T2 = (D / (2 J))^(1/3) and the time 4 T2. A reference no faster than this keeps its own
    jerk within J; the plant's jerk comes on top.
    """
    D = abs(move)
    T23 = math.sqrt(v_top / jerk_max)
    if D / v_top >= 2.0 * T23:
        return D / v_top + 2.0 * T23
    return 4.0 * (D / (2.0 * jerk_max)) ** (1.0 / 3.0)


__all__ = ["REFERENCE_KINDS", "SHAPE_NAMES", "initial_shape", "jerk_limited_min_time", "reference_duration",
           "reference_samples", "scurve_widths", "shape_dict", "shape_from_theta", "shape_theta"]
