"""The IEHA vector field: the subsystems of MODEL.md section 3 composed.

The loop kind ``closed_loop`` is normally a static bool (plain Python branching: the
open loop's field does not contain the PI law). It may also be a traced boolean
(`ieha_jax.simulate_sequence` running open- and closed-loop signals in one scan):
the PI command and the integrator rate are then selected with `jnp.where`, which gives
the same values as the static path and, in open loop, a zero derivative with respect
to z.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .actuator import chamber_pressure_rate, payload_acceleration
from .barrel import barrel_acceleration, barrel_rest_phi
from .controller import integrator_rate, pi_command
from .pump import delivered_flow
from .types import InputValues, Params, State
from .valve import valve_chamber_rate, valve_flow, valve_opening


def is_static_loop(closed_loop) -> bool:
    """Whether the loop kind is a static choice (a Python or numpy bool), not traced data."""
    return isinstance(closed_loop, (bool, np.bool_))


def valve_command(state: State, u: InputValues, params: Params, *, closed_loop=False):
    """The spool position X [m]: the input X in open loop, the PI output (with the velocity
    feedforward k_ff dY_ref/dt, MODEL.md section 3 v1.1) in closed loop.

    ``closed_loop``: a static bool, or a traced boolean that selects per value."""
    if not is_static_loop(closed_loop):
        return jnp.where(closed_loop, pi_command(u.Y_ref - state.Y, state.z, params, dY_ref=u.dY_ref), u.X)
    if closed_loop:
        return pi_command(u.Y_ref - state.Y, state.z, params, dY_ref=u.dY_ref)
    return u.X


def state_rates(state: State, u: InputValues, params: Params, *, closed_loop=False,
                anti_windup: bool = False) -> State:
    """d(state)/dt for the inputs ``u`` at the same instant (MODEL.md section 3).

    ``closed_loop``: a static bool, or a traced boolean (then z' is the integrator rate
    where it is true and 0 where it is false)."""
    s, p = state, params
    X = valve_command(s, u, p, closed_loop=closed_loop)
    Q_e = valve_flow(valve_opening(X, s.E), s.phi, p)
    Q = delivered_flow(s.E, s.P_v, u.omega, p)
    if not is_static_loop(closed_loop):
        dz = jnp.where(closed_loop, integrator_rate(u.Y_ref - s.Y, s.z, p, anti_windup=anti_windup,
                                                    dY_ref=u.dY_ref),
                       jnp.zeros_like(s.z))
    elif closed_loop:
        dz = integrator_rate(u.Y_ref - s.Y, s.z, p, anti_windup=anti_windup, dY_ref=u.dY_ref)
    else:
        dz = jnp.zeros_like(s.z)
    return State(
        E=s.dE,
        dE=barrel_acceleration(s.E, s.dE, s.phi, s.P_v, u.theta, p),
        phi=valve_chamber_rate(Q_e, s.dE, p),
        Y=s.dY,
        dY=payload_acceleration(s.dY, s.P_v, u.F_c, p),
        P_v=chamber_pressure_rate(Q, s.Y, s.dY, p),
        z=dz,
    )


def vector_field(t, state: State, inputs, params: Params, *, anti_windup: bool = False) -> State:
    """f(t, state, inputs, params): d(state)/dt at time ``t`` for an input signal.

    ``inputs`` is a `PiecewiseLinearInputs` or `FunctionInputs`; its ``closed_loop``
    attribute selects the loop. Convenience for users and tests; the integrator works
    segment by segment with `state_rates`.
    """
    return state_rates(state, input_values_at(inputs, t), params, closed_loop=inputs.closed_loop,
                       anti_windup=anti_windup)


def input_values_at(inputs, t) -> InputValues:
    """The inputs at an arbitrary time ``t`` inside ``[t[0], t[-1]]``."""
    t = jnp.asarray(t)
    k = jnp.clip(jnp.searchsorted(inputs.t, t, side="right") - 1, 0, inputs.t.shape[0] - 2)
    seg = {key: _take(v, k) for key, v in inputs.segments().items()}
    return inputs.segment_at(seg, t - seg["t0"])


def _take(tree, k):
    import jax

    return jax.tree_util.tree_map(lambda a: a[k], tree)


def rest_state(u0: InputValues, params: Params, *, closed_loop: bool = False) -> State:
    """Initial state of MODEL.md section 5: rest at the first sample.

    Open loop: E = X(0) clipped to [-E_max, E_max]; closed loop: E = 0 and z = 0.
    Both: dE = 0, Y = 0, dY = 0, P_v = F_c(0) / S_v, and phi balancing the pistons
    (phi = -S_p P_v / (2 S_e) at theta(0) = 0).
    """
    p = params
    P_v = u0.F_c / p.S_v
    if closed_loop:
        E = jnp.zeros_like(P_v)
    else:
        E = jnp.clip(u0.X, -p.E_max, p.E_max)
    zero = jnp.zeros_like(P_v)
    return State(E=E + zero, dE=zero, phi=barrel_rest_phi(P_v, u0.theta, p), Y=zero, dY=zero,
                 P_v=P_v, z=zero)
