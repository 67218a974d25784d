"""Replay of a tuned move in the independent numpy implementation of MODEL.md
(tests/reference_numpy.py, scipy's Radau): the reference CSV's piecewise-linear Y_ref and
its slope, the gains with k_ff, from rest; the metrics of `identification.tuning.metrics`
on the replayed Y and the analytic jerk along the vector field."""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from identification.tuning.metrics import step_metrics
from reference_numpy import NumpyIEHA, constant_speed, piecewise_linear


def replay_move(t, yref, gains: dict, move: float, *, F_c=None, omega: float = 3000 * 2 * np.pi / 60,
                params: dict | None = None, rtol: float = 1e-6) -> dict:
    """``{"t", "Y", "jerk", "metrics"}`` of the closed loop on the samples ``t``, ``yref``
    [s, m] with ``gains`` {"k_p", "k_i", "k_ff"} (and ``X_max``...) over the numpy model;
    ``F_c``: force samples [N] (piecewise linear, default none)."""
    t, yref = np.asarray(t, float), np.asarray(yref, float)
    f, slope = piecewise_linear(t, yref)
    fc, dfc = (None, None) if F_c is None else piecewise_linear(t, F_c)
    w, th = constant_speed(omega)
    model = NumpyIEHA(dict(params or {}, **gains), Y_ref=f, dY_ref=slope, F_c=fc, dF_c=dfc, omega=w, theta=th)
    # While the reference (or the force) moves, the feedforward's slope jumps at every
    # sample: steps of at most one sample interval there; after it, free steps.
    moving = np.nonzero((np.diff(yref) != 0) | (np.diff(F_c) != 0 if F_c is not None else False))[0]
    k_end = min(t.size - 1, int(moving[-1]) + 2) if moving.size else 1
    scales = np.array([5e-4, 0.5, 1e5, 0.1, 0.1, 1e6, 0.1])
    y0, Ys, ts = model.initial_state(), [], []
    for a, b, max_step in ((0, k_end, float(np.max(np.diff(t)))), (k_end, t.size - 1, np.inf)):
        if b <= a:
            continue
        with np.errstate(over="ignore"):
            sol = solve_ivp(model.rhs, (t[a], t[b]), y0, method="Radau", t_eval=t[a:b + 1], rtol=rtol,
                            atol=rtol * 1e-1 * scales, max_step=max_step)
        if sol.status != 0:
            raise RuntimeError(f"the numpy replay failed: {sol.message}")
        y0 = sol.y[:, -1]
        keep = slice(0, None) if not ts else slice(1, None)
        ts.append(sol.t[keep])
        Ys.append(sol.y[:, keep])
    tt, ys = np.concatenate(ts), np.concatenate(Ys, axis=1)
    jerk = np.array([model.jerk(ti, ys[:, i]) for i, ti in enumerate(tt)])
    return {"t": tt, "Y": ys[3], "jerk": jerk, "metrics": step_metrics(tt, ys[3], move, jerk=jerk)}
