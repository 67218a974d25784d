"""The steady flow bench of MODEL.md section 5 (seed section 4, Figs. 9 and 10), simulated.

The bench holds the valve at X = E0 and the line at a pressure P, and reports the
delivered flow averaged over whole shaft revolutions at steady state. MODEL.md says
that this average equals its formula for Q (`delivered_flow`); `simulate_steady_bench`
runs the full transient model on such a bench so that the claim can be checked, and
so that identification can compare a flow curve with the model it fits.

How the line is held: the bench has no pressure source, so a constant external force
on the payload holds it, F_c = S_v P - F_f(v0) with v0 = Q(E0, P, omega) / S_v the
velocity at which the pump's flow leaves the actuator. The run starts from that
steady motion (E = E0, dE = 0, phi balancing the pistons, dY = v0, P_v = P), which is
an equilibrium of the vector field at t = 0; the only excitation is then the pistons'
force S_p P_v cos(theta) turning with the shaft, and ``settle_revolutions`` let the
transient of its onset pass. The valve holds the barrel only to within its
flow-direction band x_eps, inside which the barrel wanders from revolution to
revolution, so the mean E (and with it the flow) can differ from E0 by up to
~x_eps / E0 relative (measured up to ~1e-3 at 0.13 mm); the identity
flow = Q(mean E, mean P_v, omega) holds whatever the wander, Q being linear in E and P_v.

What is measured: over the last ``revolutions`` whole revolutions, the flow into the
actuator as a flowmeter on the line sees it,

    flow = S_v (Y_end - Y_start) / T + (1 / T) integral (V_v(Y) / B) dP_v,

(the second, compressibility, term averages out at periodic steady state), and the
time means of P_v and E. The state is recorded at every integration step (the barrel
carries fast ripple that a coarser sampling would alias into the means).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .actuator import chamber_volume
from .barrel import barrel_rest_phi
from .friction import friction_force
from .inputs import PiecewiseLinearInputs
from .pump import delivered_flow
from .simulate import DEFAULT_DT, simulate
from .types import Params, State


class BenchResult(NamedTuple):
    """Revolution averages of a simulated steady bench (SI units)."""

    flow: Any
    """Flow into the actuator averaged over whole revolutions [m^3/s]."""
    pressure: Any
    """Mean line pressure P_v [Pa]."""
    eccentricity: Any
    """Mean barrel eccentricity E [m]."""
    force: Any
    """The constant external force F_c that held the line [N]."""
    finite: Any
    """True when the simulation stayed finite."""


def bench_force(E0, P_line, omega, params: Params):
    """F_c = S_v P - F_f(v0) [N]: the force that holds the line at ``P_line`` [Pa] while
    the payload moves at v0 = Q(E0, P_line, omega) / S_v."""
    v0 = delivered_flow(E0, P_line, omega, params) / params.S_v
    return params.S_v * P_line - friction_force(v0, params)


def bench_initial_state(E0, P_line, omega, params: Params) -> State:
    """The steady motion the bench starts from: E = E0, dE = 0, phi balancing the pistons
    at theta = 0, Y = 0, dY = Q(E0, P_line, omega) / S_v, P_v = P_line, z = 0."""
    P_v = jnp.asarray(P_line) + jnp.zeros_like(jnp.asarray(E0))
    zero = jnp.zeros_like(P_v)
    dY = delivered_flow(E0, P_v, omega, params) / params.S_v
    return State(E=jnp.asarray(E0) + zero, dE=zero, phi=barrel_rest_phi(P_v, zero, params),
                 Y=zero, dY=dY + zero, P_v=P_v, z=zero)


def simulate_steady_bench(E0, P_line, omega, params: Params, *, dt: float = DEFAULT_DT,
                          revolutions: int = 4, settle_revolutions: int = 2,
                          steps_per_revolution: int | None = None, method: str = "sdirk2",
                          newton_tol: float | None = None) -> BenchResult:
    """Simulate the steady flow bench and average over whole shaft revolutions.

    Args:
      E0: valve position, X = E0 [m] (the bench's eccentricity setting).
      P_line: line pressure the bench holds [Pa].
      omega: shaft speed [rad/s], > 0.
      params: the model parameters.
      dt: maximal integration step [s]; with ``steps_per_revolution`` not given, one
        revolution takes ``ceil(2 pi / (omega dt))`` equal steps (``omega`` must then be
        concrete, i.e. not traced).
      revolutions: whole revolutions averaged over (static).
      settle_revolutions: revolutions run first and discarded (static).
      steps_per_revolution: integration steps per revolution (static); required when
        ``omega`` is traced (inside `jit` or `vmap`), e.g. ``ceil(2 pi / (min omega dt))``.
      method, newton_tol: integration scheme and Newton tolerance, as in `simulate`.

    Returns:
      A `BenchResult`; compare ``flow`` with ``delivered_flow(eccentricity, pressure, omega)``.

    Example:
      >>> from ieha_jax import Params, RPM, simulate_steady_bench
      >>> res = simulate_steady_bench(1.3e-4, 5e5, 3000 * RPM, Params())
      >>> flow_lpm = float(res.flow) * 60000.0
    """
    revolutions, settle_revolutions = int(revolutions), int(settle_revolutions)
    if revolutions < 1 or settle_revolutions < 0:
        raise ValueError(
            f"revolutions must be at least 1 and settle_revolutions at least 0, got "
            f"{revolutions} and {settle_revolutions}"
        )
    if steps_per_revolution is None:
        if isinstance(omega, jax.core.Tracer):
            raise ValueError(
                "the shaft speed is traced (inside jit or vmap), so the number of steps per "
                "revolution cannot be derived from dt; pass steps_per_revolution= explicitly"
            )
        w = float(omega)
        if not w > 0.0:
            raise ValueError(f"the bench needs a positive shaft speed, got omega = {w} rad/s")
        steps_per_revolution = math.ceil(2.0 * math.pi / (w * dt) - 1e-9)
    n = int(steps_per_revolution)
    if n < 1:
        raise ValueError(f"steps_per_revolution must be at least 1, got {n}")

    p = params
    omega = jnp.asarray(omega)
    dtype = jnp.result_type(omega, jnp.asarray(E0), jnp.asarray(P_line), float)
    T_rev = 2.0 * math.pi / omega
    n_total = n * (settle_revolutions + revolutions)
    t = jnp.arange(n_total + 1, dtype=dtype) * (T_rev / n)
    F_c = bench_force(E0, P_line, omega, p)
    inputs = PiecewiseLinearInputs.open_loop(t, E0, F_c, omega)
    s0 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype=dtype),
                                bench_initial_state(E0, P_line, omega, p))
    traj = simulate(inputs, p, method=method, newton_tol=newton_tol, n_substeps=1, initial_state=s0)

    k0 = n * settle_revolutions
    s = jax.tree_util.tree_map(lambda a: a[k0:], traj.state)
    T = revolutions * T_rev

    def mean(a):  # trapezoid rule on the step grid, over whole revolutions
        return (jnp.sum(a) - 0.5 * (a[0] + a[-1])) / (a.shape[0] - 1)

    V = chamber_volume(s.Y, p)
    compressed = jnp.sum(0.5 * (V[1:] + V[:-1]) * (s.P_v[1:] - s.P_v[:-1])) / p.B
    flow = (p.S_v * (s.Y[-1] - s.Y[0]) + compressed) / T
    return BenchResult(flow=flow, pressure=mean(s.P_v), eccentricity=mean(s.E), force=F_c,
                       finite=traj.finite)
