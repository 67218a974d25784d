"""Actuator chamber and payload (`ieha_jax.actuator`): the incompressible limit."""

from __future__ import annotations

import numpy as np

from ieha_jax import Params, chamber_pressure_rate, chamber_volume, payload_acceleration
from scenarios import relative_error, run, valve_step_inputs

B_INCOMPRESSIBLE = 1e12


def test_incompressible_limit_is_stable_and_delivers_Q_equals_S_v_dY():
    """B = 1e12 (600x the nominal, the actuator-chamber rate B/V_v ~ 7e16 Pa/m^3) at the
    default dt = 1e-5 s: the run stays finite and bounded, and the pump's flow all goes
    into moving the piston, Q = S_v dY.

    Stability: dt = 5e-6 gives the same trajectory within 2 % of range (an unstable or
    ringing step gives NaN or O(1)). Not tighter: the valve's 0.1 ms ramp kinks the
    input, and at this B the hydraulic response to a kink is a boundary layer far
    shorter than a step, which the L-stable scheme damps at first order only (measured
    against Radau: 1.7 % of P_v's range at 1e-5, 0.7 % at 5e-6, right after the ramp;
    a smooth 0.2 ms sigmoid step gives 1.6e-5 at 1e-5, second order).

    The residual Q - S_v dY is the compressibility flow (V_v/B) dP_v/dt: on this step
    it is 59 % of Q's range at the nominal B (the hydraulic spring rings) and ~0.3 % at
    B = 1e12 (the ramp jerks the payload through the ~2e4 rad/s hydraulic mode); 1 %.
    """
    p = Params(B=B_INCOMPRESSIBLE)
    u = valve_step_inputs(3e-4, 0.0)
    traj = run(u, p, dt=1e-5)
    assert bool(traj.finite)
    finer = run(u, p, dt=5e-6)
    for k in ("E", "Y", "P_v"):
        assert relative_error(getattr(traj.state, k), getattr(finer.state, k)) < 2e-2, k
    Q, v = np.asarray(traj.Q), np.asarray(traj.velocity)
    assert np.ptp(Q) > 0.0
    assert np.max(np.abs(Q - p.S_v * v)) / np.ptp(Q) < 1e-2


def test_chamber_balance():
    """(V_v(Y)/B) dP_v/dt = Q - S_v dY with V_v(Y) = V0 + S_v (L0/2 + Y) (a volume)."""
    p = Params()
    Y, dY, Q = 0.01, 0.02, 3e-6
    V = p.V0 + p.S_v * (p.L0 / 2 + Y)
    assert float(chamber_volume(Y, p)) == V
    np.testing.assert_allclose(chamber_pressure_rate(Q, Y, dY, p) * V / p.B, Q - p.S_v * dY,
                               rtol=1e-12)


def test_payload_force_balance():
    """m ddY = S_v P_v - F_c - F_f(dY); at dY = 0 the friction vanishes."""
    p = Params()
    np.testing.assert_allclose(payload_acceleration(0.0, 1e6, 100.0, p) * p.m,
                               p.S_v * 1e6 - 100.0, rtol=1e-12)
