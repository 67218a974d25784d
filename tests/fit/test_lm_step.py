"""The bound on one coordinate's step (`lm_step.damped_step`): a weakly determined
coordinate whose Gauss-Newton step passes ``max_step`` is held at the bound, and the
others take their own step instead of being damped with it."""

from __future__ import annotations

import jax.numpy as jnp

from identification.fit.optimize import Tolerances, bind_data, levenberg_marquardt, make_residual_functions


def _residuals(u, s, d):
    # A well-determined coordinate (optimum 2) and a weak one (optimum 100), decoupled.
    return jnp.stack([10.0 * (u[0] - 2.0), 1e-3 * (u[1] - 100.0)]) / s[0]


def test_the_weak_coordinate_is_held_and_the_strong_one_takes_its_whole_step():
    res, res_jac = make_residual_functions(_residuals)
    res_jac_fn = bind_data(res_jac, {})
    out = levenberg_marquardt(None, res_jac_fn, jnp.asarray([1.0, 1.0]), jnp.asarray([1.0]),
                              tol=Tolerances(max_iter=1, max_step=3.0))
    # lambda raised for both (the old step) would have moved u0 by 1/33 of its step.
    assert abs(float(out.u[0]) - 2.0) < 1e-9
    assert abs(float(out.u[1]) - 4.0) < 1e-9  # held at the bound: 1 + 3
    unbounded = levenberg_marquardt(None, res_jac_fn, jnp.asarray([1.0, 1.0]), jnp.asarray([1.0]),
                                    tol=Tolerances(max_iter=1))
    assert abs(float(unbounded.u[1]) - 100.0) < 1e-6
