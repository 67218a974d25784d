"""Simulation: the integrator under `jax.lax.scan`, and the outputs of the issue's API.

The time axis is the input signal's sample grid ``t``. The outer scan runs over the
segments between samples, the inner scan over ``n_substeps`` equal sub-steps of each
segment, so the state is available exactly at every sample time and the step never
exceeds ``dt`` (``n_substeps = ceil(max segment / dt)``; a CSV sampled at 10 kHz with
dt = 1e-5 s gets 10 sub-steps of exactly 1e-5 s).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .dynamics import rest_state, state_rates, valve_command
from .integrate import MAX_NEWTON, STATE_SCALES, get_stepper, initial_carry
from .pump import delivered_flow
from .types import InputValues, Params, State
from .valve import valve_flow, valve_opening

DEFAULT_DT = 1e-5
"""Default maximal step [s]: stable for MODEL.md's parameters and accurate to ~1e-5 of range."""


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """A simulated trajectory at the recorded sample times (SI units).

    ``finite`` is False when any value became NaN or inf: inside `jit` it is a status,
    not an exception; `check_finite` turns it into one.
    """

    t: Any
    """Sample times [s]."""
    state: State
    """All states at the sample times."""
    inputs: InputValues
    """The inputs at the sample times."""
    X: Any
    """Spool position X [m] (the PI output in closed loop)."""
    x_v: Any
    """Valve opening X - E [m]."""
    Q: Any
    """Delivered flow of the pump [m^3/s]."""
    Q_e: Any
    """Valve flow [m^3/s]."""
    velocity: Any
    """Payload velocity dY [m/s]."""
    acceleration: Any
    """Payload acceleration ddY from the vector field [m/s^2]."""
    jerk: Any
    """Payload jerk Y''' = d(ddY)/dt along the trajectory, by `jax.jvp` [m/s^3]."""
    finite: Any
    """True when every value stayed finite."""
    converged: Any
    """True when every implicit stage met the Newton tolerance (`ieha_jax.integrate`)."""
    newton_iterations: Any
    """Chord iterations over the whole run (the integrator's work)."""

    def check_finite(self) -> "Trajectory":
        """Raise ``FloatingPointError`` when the simulation produced NaN or inf (outside `jit`)."""
        if not bool(self.finite):
            raise FloatingPointError(
                "the simulation produced NaN or inf; reduce dt or check the parameters"
            )
        return self


jax.tree_util.register_dataclass(
    Trajectory,
    data_fields=[f.name for f in dataclasses.fields(Trajectory)],
    meta_fields=[],
)


def substeps_for(t, dt: float) -> int:
    """Number of equal sub-steps per segment so that no step exceeds ``dt``."""
    if isinstance(t, jax.core.Tracer):
        raise ValueError(
            "the sample times are traced (inside jit), so the number of sub-steps cannot be "
            "derived from dt; pass n_substeps= explicitly or keep the inputs outside jit"
        )
    h = float(np.max(np.diff(np.asarray(t))))
    return max(1, math.ceil(h / dt - 1e-9))


def simulate(inputs, params: Params, *, dt: float = DEFAULT_DT, method: str = "sdirk2",
             newton_tol: float | None = None, max_newton: int = MAX_NEWTON,
             anti_windup: bool = False, record_every: int = 1, n_substeps: int | None = None,
             initial_state: State | None = None, checkpoint: bool = False) -> Trajectory:
    """Simulate the IEHA over the input signal's time grid.

    Args:
      inputs: a `PiecewiseLinearInputs` or `FunctionInputs`; ``inputs.closed_loop``
        selects open loop (X given) or closed loop (Y_ref given, X from the PI law with
        the gains in ``params``).
      params: the model parameters.
      dt: maximal integration step [s] (static).
      method: ``"sdirk2"`` (default, order 2), ``"sdirk3"``, ``"esdirk4"``,
        ``"kvaerno4"``, ``"kvaerno5"``, ``"ros2"`` or ``"euler"`` (see
        `ieha_jax.integrate`); static.
      newton_tol: Newton tolerance on the scaled states (static; default 1e-8 in
        float64, 1e-5 in float32).
      max_newton: chord iterations a stage may take (static); a stage that needs more
        leaves ``converged`` False.
      anti_windup: back-calculation anti-windup of the PI integrator (closed loop only).
      record_every: record every k-th sample only (long runs); the number of segments
        must be a multiple of it.
      n_substeps: sub-steps per segment; by default derived from ``dt`` and ``inputs.t``.
      initial_state: by default rest at the first sample (MODEL.md section 5).
      checkpoint: rematerialise each recorded block in reverse mode (memory for time).

    Returns:
      A `Trajectory` at the recorded sample times.

    Example:
      >>> import jax.numpy as jnp
      >>> from ieha_jax import Params, PiecewiseLinearInputs, simulate, RPM
      >>> t = jnp.linspace(0.0, 0.01, 101)
      >>> u = PiecewiseLinearInputs.open_loop(t, X=jnp.where(t > 1e-3, 2e-4, 0.0), F_c=0.0,
      ...                                     omega=3000 * RPM)
      >>> traj = simulate(u, Params())
    """
    closed_loop = bool(inputs.closed_loop)
    step = get_stepper(method, closed_loop=closed_loop, tol=newton_tol, max_iter=max_newton)
    if n_substeps is None:
        n_substeps = substeps_for(inputs.t, dt)
    n_substeps = int(n_substeps)
    n_seg = inputs.t.shape[0] - 1
    if record_every < 1 or n_seg % record_every:
        raise ValueError(
            f"record_every={record_every} must divide the number of segments ({n_seg})"
        )

    dtype = jnp.result_type(inputs.t)
    scales = jnp.asarray(STATE_SCALES, dtype=dtype)
    u_samples = inputs.values_at_samples()
    u0 = jax.tree_util.tree_map(lambda a: a[0], u_samples)
    if initial_state is None:
        initial_state = rest_state(u0, params, closed_loop=closed_loop)
    y0 = initial_state.to_array().astype(dtype) / scales

    def scaled_field(seg, tau):
        def f(y):
            u = inputs.segment_at(seg, tau)
            rates = state_rates(State.from_array(y * scales), u, params, closed_loop=closed_loop,
                                anti_windup=anti_windup)
            return rates.to_array() / scales
        return f

    def segment(carry, seg):
        h = seg["h"] / n_substeps

        def sub(carry, j):
            y, k, iters, ok = carry
            tau = j * h
            y, k, n_it, conv = step(y, k, lambda dtau: scaled_field(seg, tau + dtau), h)
            return (y, k, iters + n_it, ok * conv), None

        carry, _ = jax.lax.scan(sub, carry, jnp.arange(n_substeps, dtype=dtype))
        return carry

    def block(carry, segs):
        # record_every segments, then record the state once.
        carry, _ = jax.lax.scan(lambda c, s: (segment(c, s), None), carry, segs)
        return carry, carry[0]

    if checkpoint:
        block = jax.checkpoint(block)

    segs = inputs.segments()
    segs = jax.tree_util.tree_map(
        lambda a: a.reshape((n_seg // record_every, record_every) + a.shape[1:]), segs)
    # The carry: the state, its rate (the first stage's predictor), and the Newton counters.
    seg0 = jax.tree_util.tree_map(lambda a: a[0], inputs.segments())
    k0 = scaled_field(seg0, jnp.zeros((), dtype))(y0)
    zero = jnp.zeros((), dtype)
    # The rest state may not depend on the differentiated parameters (a symbolic zero
    # tangent), while the state inside the scan does: JAX's scan JVP and batching rules
    # then trace each nested scan body twice to find that out (2^3 traces of the step
    # for jacfwd). Adding 0 * k0 (k0 depends on every parameter of the vector field)
    # gives y0 a tangent from the start; the value is unchanged.
    y_init = y0 + 0.0 * k0
    (_, _, iters, ok), ys = jax.lax.scan(block, (y_init, initial_carry(k0), zero, zero + 1.0), segs)
    ys = jnp.concatenate([y0[None], ys], axis=0) * scales
    idx = slice(None, None, record_every)
    u_rec = jax.tree_util.tree_map(lambda a: a[idx], u_samples)
    du_rec = jax.tree_util.tree_map(lambda a: a[idx], inputs.rates_at_samples())
    return _outputs(inputs.t[idx], State.from_array(ys), u_rec, du_rec, params,
                    closed_loop=closed_loop, anti_windup=anti_windup, converged=ok > 0.5,
                    newton_iterations=jax.lax.stop_gradient(iters))


def _outputs(t, states: State, u: InputValues, du: InputValues, params: Params, *,
             closed_loop: bool, anti_windup: bool, converged, newton_iterations) -> Trajectory:
    def at_sample(s, ui, dui):
        rates_fn = lambda s_, u_: state_rates(s_, u_, params, closed_loop=closed_loop,  # noqa: E731
                                              anti_windup=anti_windup)
        rates, drates = jax.jvp(rates_fn, (s, ui), (rates_fn(s, ui), dui))
        X = valve_command(s, ui, params, closed_loop=closed_loop)
        x_v = valve_opening(X, s.E)
        return dict(
            X=X,
            x_v=x_v,
            Q=delivered_flow(s.E, s.P_v, ui.omega, params),
            Q_e=valve_flow(x_v, s.phi, params),
            velocity=s.dY,
            acceleration=rates.dY,
            jerk=drates.dY,
        )

    out = jax.vmap(at_sample)(states, u, du)
    leaves = jax.tree_util.tree_leaves((states, out))
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in leaves]))
    return Trajectory(t=t, state=states, inputs=u, finite=finite, converged=converged,
                      newton_iterations=newton_iterations, **out)
