"""An independent numpy implementation of MODEL.md, solved by scipy's Radau.

Written from MODEL.md directly (not by calling ieha_jax), so that agreement with the
JAX simulator tests both the equations and the integrator. Used by the tests and by
the benchmarks as the "what a user would write by hand" comparator.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

NOMINAL = dict(
    m=10.0, S_v=2.35e-4, m_e=0.09, N_p=15.0, S_p=1.9e-5, S_e=1.64e-4, E_max=5e-4, R=2.5e-3,
    rho=840.0, P0=1e5, B=1.6e9, L0=0.1, V0=2e-6, V_e=3.3e-7, p_tr=1e3, x_eps=1e-6, v_eps=1e-3,
    k_stop=1e7, c_stop=200.0, k_p=0.01, k_i=0.3, X_max=1e-3, k_ff=0.0,
    C_d=0.62, K_leak=5e-14, omega_c=30.0, F_C=5.0, b_v=800.0, b_e=0.5,
    F_S=10.0, v_s=5e-3, K_t=0.0, n_fill=2.0,
)
MECHANISMS = ("stribeck", "turbulent_leak", "fill_exponent")  # MODEL.md section 6
K_STOP = 1e6  # MODEL.md's k of softplus_k / step_k [1/m]


def _softplus(x):
    kx = K_STOP * x
    return (np.maximum(kx, 0.0) + np.log1p(np.exp(-np.abs(kx)))) / K_STOP


def _step(x):
    return 0.5 * (1.0 + np.tanh(K_STOP * x))


class NumpyIEHA:
    """MODEL.md section 3 as a numpy right-hand side; inputs are callables of time.

    ``dY_ref``: the reference's slope dY_ref/dt for the velocity feedforward k_ff (MODEL.md
    section 3, v1.1); default 0. `piecewise_linear` makes both from samples.
    ``mechanisms``: the active variants of MODEL.md section 6 (v1.2)."""

    def __init__(self, params=None, *, X=None, Y_ref=None, F_c=None, omega, theta=None, dY_ref=None,
                 dF_c=None, mechanisms=()):
        self.p = dict(NOMINAL, **(params or {}))
        self.mechanisms = tuple(mechanisms)
        assert set(self.mechanisms) <= set(MECHANISMS), mechanisms
        self.X, self.Y_ref = X, Y_ref
        self.dY_ref = dY_ref or (lambda t: 0.0)
        self.F_c = F_c or (lambda t: 0.0)
        self.dF_c = dF_c or (lambda t: 0.0)
        self.omega = omega
        self.theta = theta
        self.closed_loop = Y_ref is not None

    def rhs(self, t, y):
        p = self.p
        E, dE, phi, Y, dY, P_v, z = y
        om = self.omega(t)
        th = self.theta(t)
        if self.closed_loop:
            e = self.Y_ref(t) - Y
            X = min(max(p["k_p"] * e + p["k_i"] * z + p["k_ff"] * self.dY_ref(t), -p["X_max"]), p["X_max"])
            dz = e
        else:
            X = self.X(t)
            dz = 0.0
        x_v = X - E
        dp = p["P0"] / 2 - math.tanh(x_v / p["x_eps"]) * phi
        Q_e = p["C_d"] * 2 * math.pi * p["R"] * x_v * math.sqrt(2 / p["rho"]) * dp / (dp**2 + p["p_tr"] ** 2) ** 0.25
        dphi = p["B"] / p["V_e"] * (Q_e - p["S_e"] * dE)
        F_stop = (-p["k_stop"] * (_softplus(E - p["E_max"]) - _softplus(-p["E_max"] - E))
                  - p["c_stop"] * dE * (_step(E - p["E_max"]) + _step(-p["E_max"] - E)))
        ddE = (2 * p["S_e"] * phi + p["S_p"] * P_v * math.cos(th) - p["b_e"] * dE + F_stop) / p["m_e"]
        Q = self.flow(E, P_v, om)
        V_v = p["V0"] + p["S_v"] * (p["L0"] / 2 + Y)
        dP = p["B"] / V_v * (Q - p["S_v"] * dY)
        F_f = self.friction(dY)
        ddY = (p["S_v"] * P_v - self.F_c(t) - F_f) / p["m"]
        return np.array([dE, ddE, dphi, dY, ddY, dP, dz])

    def fill(self, om):
        """eta_fill, MODEL.md section 3 (n = 2) or section 6 (n = n_fill)."""
        p = self.p
        n = p["n_fill"] if "fill_exponent" in self.mechanisms else 2.0
        a = abs(om)
        if a == 0.0:
            return 0.0
        den = a**n + p["omega_c"] ** n
        return a**n / den

    def flow(self, E, P_v, om):
        """Q of MODEL.md section 3, with section 6's turbulent leakage when active."""
        p = self.p
        Q = 2 * p["N_p"] * p["S_p"] * om / (2 * math.pi) * E * self.fill(om) - p["K_leak"] * P_v
        if "turbulent_leak" in self.mechanisms:
            Q -= p["K_t"] * P_v / (P_v**2 + p["p_tr"] ** 2) ** 0.25
        return Q

    def friction(self, v):
        """F_f of MODEL.md section 3, with section 6's Stribeck level when active."""
        p = self.p
        level = p["F_C"]
        if "stribeck" in self.mechanisms:
            level += (p["F_S"] - p["F_C"]) * math.exp(-((v / p["v_s"]) ** 2))
        return level * math.tanh(v / p["v_eps"]) + p["b_v"] * v

    def jerk(self, t, y):
        """Y''' = d/dt of ddY along the vector field (MODEL.md section 3), analytically:
        m Y''' = S_v dP_v/dt - dF_c/dt - F_f'(dY) ddY."""
        p = self.p
        r = self.rhs(t, y)
        dY, ddY, dP = y[4], r[4], r[5]
        if "stribeck" in self.mechanisms:  # F_f'(dY) by a central difference
            h = 1e-7 * max(abs(dY), p["v_eps"])
            dF_f = (self.friction(dY + h) - self.friction(dY - h)) / (2 * h)
        else:
            dF_f = p["F_C"] * (1.0 - math.tanh(dY / p["v_eps"]) ** 2) / p["v_eps"] + p["b_v"]
        return (p["S_v"] * dP - self.dF_c(t) - dF_f * ddY) / p["m"]

    def initial_state(self):
        p = self.p
        P_v = self.F_c(0.0) / p["S_v"]
        E = 0.0 if self.closed_loop else min(max(self.X(0.0), -p["E_max"]), p["E_max"])
        phi = -p["S_p"] * P_v * math.cos(self.theta(0.0)) / (2 * p["S_e"])
        return np.array([E, 0.0, phi, 0.0, 0.0, P_v, 0.0])

    def solve(self, t_eval, rtol=1e-9, atol_scale=1e-9, max_step=np.inf, **kw):
        """Radau from rest; atol is ``atol_scale`` times each state's typical size."""
        scales = np.array([5e-4, 0.5, 1e5, 0.1, 0.1, 1e6, 0.1])
        return solve_ivp(self.rhs, (t_eval[0], t_eval[-1]), self.initial_state(), method="Radau",
                         t_eval=t_eval, rtol=rtol, atol=atol_scale * scales, max_step=max_step, **kw)


def constant_speed(omega):
    return (lambda t: omega), (lambda t: omega * t)


def piecewise_linear(t, values):
    """``(f, slope)``: the piecewise-linear interpolant of samples (MODEL.md section 1) and
    its slope, right-continuous, 0 after the last sample (MODEL.md section 3, dY_ref/dt)."""
    t, values = np.asarray(t, float), np.asarray(values, float)
    d = np.diff(values) / np.diff(t)

    def f(tt):
        return float(np.interp(tt, t, values))

    def slope(tt):
        k = int(np.searchsorted(t, tt, side="right")) - 1
        return float(d[k]) if 0 <= k < d.size else 0.0

    return f, slope
