"""Simulation: the integrator under `jax.lax.scan`, and the outputs of the issue's API.

The time axis is the input signal's sample grid ``t``. The outer scan runs over the
segments between samples, the inner scan over ``n_substeps`` equal sub-steps of each
segment, so the state is available exactly at every sample time and the step never
exceeds ``dt`` (``n_substeps = ceil(max segment / dt)``; a CSV sampled at 10 kHz with
dt = 1e-5 s gets 10 sub-steps of exactly 1e-5 s).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .dynamics import is_static_loop, rest_state, state_rates, valve_command
from .inputs import PiecewiseLinearInputs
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
      initial_state: by default rest at the first sample (MODEL.md section 5); may be
        traced and differentiated (a late-started recording's state, MODEL.md section 5).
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
    field = _scaled_field(inputs.segment_at, params, scales, closed_loop, anti_windup)
    sub_steps = _substeps_scan(step, field, n_substeps, dtype)

    def segment(carry, seg):
        y, k, iters, ok = carry
        y, k, n_it, conv = sub_steps(y, k, seg)
        return (y, k, iters + n_it, ok * conv)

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
    k0 = field(seg0, jnp.zeros((), dtype))(y0)
    zero = jnp.zeros((), dtype)
    (_, _, iters, ok), ys = jax.lax.scan(
        block, (_with_tangent(y0, k0), initial_carry(k0), zero, zero + 1.0), segs)
    ys = jnp.concatenate([y0[None], ys], axis=0) * scales
    idx = slice(None, None, record_every)
    u_rec = jax.tree_util.tree_map(lambda a: a[idx], u_samples)
    du_rec = jax.tree_util.tree_map(lambda a: a[idx], inputs.rates_at_samples())
    states = State.from_array(ys)
    out = _sample_outputs(states, u_rec, du_rec, params, closed_loop=closed_loop, anti_windup=anti_windup)
    return _trajectory(inputs.t[idx], states, u_rec, out, converged=ok > 0.5,
                       newton_iterations=jax.lax.stop_gradient(iters))


def simulate_sequence(signals, params: Params, *, dt: float = DEFAULT_DT, method: str = "sdirk2",
                      newton_tol: float | None = None, max_newton: int = MAX_NEWTON,
                      anti_windup: bool = False, initial_states=None,
                      n_substeps=None) -> list[Trajectory]:
    """Simulate several sampled input signals, each from its own initial state, in one scan.

    The result is what `simulate` gives for each signal on its own (with the same
    ``initial_state`` and sub-steps; by default MODEL.md's rest state at its first sample
    and ``substeps_for(s.t, dt)``), to round-off, but the signals run one after the other
    through a single `lax.scan`: the step is traced, differentiated and compiled once for
    all of them, not once per signal or per kind (a fit over several transient and
    closed-loop files sampled at different rates compiles one loop).

    How: the loop kind is data when the signals mix kinds (a flag per segment; the vector
    field selects the PI law with `jnp.where`, the Newton unknowns are the closed-loop set,
    and in open loop z's row is the identity and its correction zero, so the stepping is
    the open-loop one). The outer scan has one iteration per segment, the inner one
    max(n_i) sub-steps, each a `lax.cond` on j < n_i (static counts, so a branch under
    `jvp` and `vmap`): a segment of signal i takes its own n_i sub-steps of
    h = segment / n_i and passes the state through the rest (`_guarded_substeps`).

    Args:
      signals: `PiecewiseLinearInputs`, open or closed loop, in any mix and sampled at
        any rates.
      params: the model parameters.
      dt: maximal integration step [s] (static): each signal takes the sub-steps per
        segment that `simulate` gives it.
      method, newton_tol, max_newton, anti_windup: as in `simulate`.
      initial_states: None (every signal from rest), or one entry per signal: a `State`
        at that signal's first sample, or None for MODEL.md section 5's rest state. The
        states may be traced (a recording that starts after the test began carries its
        state at the first sample as nuisance parameters, MODEL.md section 5): the
        trajectories are differentiable with respect to every field. Y is 0 at the first
        sample by MODEL.md's convention (``y_mm`` is the displacement from there); a
        nonzero Y is simulated as given (it enters the chamber volume V_v(Y)). The shaft
        angle at the first sample belongs to the inputs:
        `PiecewiseLinearInputs.with_initial_angle`.
      n_substeps: sub-steps per segment (static): one int for every signal, or one per
        signal; by default each signal's ``substeps_for(s.t, dt)``. Give it when the
        signals are traced (arguments of a jitted function): their sample times are then
        not known when it is traced.

    Returns:
      One `Trajectory` per signal, at its sample times; ``converged`` and
      ``newton_iterations`` count that signal's steps only.
    """
    signals, kinds, initial_states = _checked_sequence(signals, initial_states)
    n_sub = _substeps_per_signal(signals, dt, n_substeps)
    # One kind: the static path of `simulate`; a mix: the kind is data (None here).
    closed_loop = kinds[0] if len(set(kinds)) == 1 else None
    step = get_stepper(method, closed_loop=closed_loop is not False, tol=newton_tol, max_iter=max_newton)
    dtype = jnp.result_type(*[s.t for s in signals])
    scales = jnp.asarray(STATE_SCALES, dtype=dtype)
    field = _scaled_field(PiecewiseLinearInputs.segment_at, params, scales, closed_loop, anti_windup)
    segment_steps = _guarded_substeps(step, field, max(n_sub), dtype)
    segs, firsts = _sequence_segments(signals, kinds, n_sub, dtype, mixed=closed_loop is None)
    n_sig = len(signals)

    y0s, k0s = [], []
    for i, s in enumerate(signals):
        start = initial_states[i]
        if start is None:
            u0 = jax.tree_util.tree_map(lambda a: a[0], s.values_at_samples())
            start = rest_state(u0, params, closed_loop=kinds[i])
        y0 = start.to_array().astype(dtype) / scales
        seg0 = jax.tree_util.tree_map(lambda a, k=firsts[i]: a[k], segs)
        k0 = field(seg0, jnp.zeros((), dtype))(y0)
        y0s.append(_with_tangent(y0, k0))
        k0s.append(k0)
    y0s, k0s = jnp.stack(y0s), jnp.stack(k0s)

    def segment(carry, seg):
        y, (k, rate), iters, ok = carry
        i = seg["signal"]
        restart = seg["restart"] > 0.5
        y = jnp.where(restart, y0s[i], y)
        k = jnp.where(restart, k0s[i], k)
        rate = jnp.where(restart, jnp.ones_like(rate), rate)
        y, carry_k, n_it, conv = segment_steps(y, (k, rate), seg)
        this = jnp.arange(n_sig) == i
        iters = iters + jnp.where(this, n_it, 0.0)
        ok = ok * jnp.where(this, conv, 1.0)
        return (y, carry_k, iters, ok), y

    init = (y0s[0], initial_carry(k0s[0]), jnp.zeros((n_sig,), dtype), jnp.ones((n_sig,), dtype))
    (_, _, iters, ok), ys = jax.lax.scan(segment, init, segs)
    # Each signal's states: its initial state, then its segments' ends.
    parts = [jnp.concatenate([y0s[i][None], ys[firsts[i]:firsts[i] + s.t.shape[0] - 1]])
             for i, s in enumerate(signals)]
    states = State.from_array(jnp.concatenate(parts) * scales)
    return _split_trajectories(signals, kinds, states, params, closed_loop, anti_windup, iters, ok)


def _split_trajectories(signals, kinds, states, params, closed_loop, anti_windup, iters, ok):
    """The outputs of all samples of a sequence in one vmap (one trace), split by signal."""
    cat = lambda parts: jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *parts)  # noqa: E731
    u_cat = cat([s.values_at_samples() for s in signals])
    du_cat = cat([s.rates_at_samples() for s in signals])
    loop = closed_loop
    if loop is None:
        loop = np.concatenate([np.full(s.t.shape[0], k) for s, k in zip(signals, kinds)])
    out = _sample_outputs(states, u_cat, du_cat, params, closed_loop=loop, anti_windup=anti_windup)
    trajs, start = [], 0
    for i, s in enumerate(signals):
        sl = lambda a, a0=start, n=s.t.shape[0]: a[a0:a0 + n]  # noqa: E731
        trajs.append(_trajectory(s.t, jax.tree_util.tree_map(sl, states), jax.tree_util.tree_map(sl, u_cat),
                                 jax.tree_util.tree_map(sl, out), converged=ok[i] > 0.5,
                                 newton_iterations=jax.lax.stop_gradient(iters[i])))
        start += s.t.shape[0]
    return trajs


def _substeps_per_signal(signals, dt, n_substeps) -> list[int]:
    """One sub-step count per signal: ``n_substeps`` (an int, or one per signal), by
    default each signal's own from ``dt``."""
    if n_substeps is None:
        return [substeps_for(s.t, dt) for s in signals]
    if isinstance(n_substeps, (int, np.integer)):
        n_substeps = [n_substeps] * len(signals)
    n_sub = [int(n) for n in n_substeps]
    if len(n_sub) != len(signals) or min(n_sub) < 1:
        raise ValueError(f"n_substeps={n_substeps!r}: give one positive int, or one per signal "
                         f"({len(signals)})")
    return n_sub


def _sequence_segments(signals, kinds, n_sub, dtype, *, mixed):
    """The outer scan's ``xs``: every signal's segments one after the other, each with
    its sub-step count n_i and the flags that restart each signal at its first segment
    and say which signal (and, ``mixed``, which loop kind) it is. Also the static index
    of each signal's first segment.

    The counts are numpy constants (of the signals' shapes and ``dt``, not of their
    values or of the parameters), so the sub-step predicate built on them stays
    unbatched under `vmap` and `jvp`, and its `lax.cond` a branch."""
    parts, firsts, offset = [], [], 0
    for i, (s, n) in enumerate(zip(signals, n_sub)):
        m = s.t.shape[0] - 1
        seg = dict(s.segments())
        seg["n"] = np.full((m,), n, dtype)
        seg["restart"] = (np.arange(m) == 0).astype(dtype)
        seg["signal"] = np.full((m,), i, np.int32)
        if mixed:
            seg["closed"] = np.full((m,), kinds[i], bool)
        parts.append(seg)
        firsts.append(offset)
        offset += m
    segs = jax.tree_util.tree_map(lambda *a: jnp.concatenate([jnp.asarray(x) for x in a]), *parts)
    return segs, firsts


def _checked_sequence(signals, initial_states) -> tuple[list, list, list]:
    """The signals as a list, whether each is closed loop, and one initial `State` or
    None per signal; trace-time mistakes raise with a sentence that says which."""
    signals = list(signals)
    if not signals:
        raise ValueError("simulate_sequence needs at least one input signal")
    if not all(isinstance(s, PiecewiseLinearInputs) for s in signals):
        raise TypeError("simulate_sequence takes PiecewiseLinearInputs only (use simulate for FunctionInputs)")
    kinds = [bool(s.closed_loop) for s in signals]
    if initial_states is None:
        return signals, kinds, [None] * len(signals)
    initial_states = list(initial_states)
    if len(initial_states) != len(signals):
        raise ValueError(f"initial_states has {len(initial_states)} entries for {len(signals)} signals; "
                         "give one State (or None for the rest state) per signal")
    for i, start in enumerate(initial_states):
        if start is not None and not isinstance(start, State):
            raise TypeError(f"initial_states[{i}] is a {type(start).__name__}; give an ieha_jax.State "
                            "or None (the rest state)")
    return signals, kinds, initial_states


@functools.partial(jax.jit, static_argnames=("closed_loop", "anti_windup"))
def _scaled_rates(y, u, params, scales, *, closed_loop, anti_windup):
    """f(t, y) / scales on scaled states.

    Under `jax.jit` so that the vector field is traced once per shape and option, not
    at every use: a stage evaluates it in its residual, its Newton matrix, its chord
    iterations and its implicit derivative, and JAX caches the jit's trace and that
    trace's derivatives and batched versions. XLA inlines it, so the compiled code is
    unchanged; measured on data/ (docs/benchmarks.md), this cut the fit's tracing time."""
    rates = state_rates(State.from_array(y * scales), u, params, closed_loop=closed_loop,
                        anti_windup=anti_windup)
    return rates.to_array() / scales


@functools.partial(jax.jit, static_argnames=("anti_windup",))
def _scaled_rates_either_loop(y, u, closed, params, scales, *, anti_windup):
    """`_scaled_rates` with the loop kind as data: ``closed`` a traced boolean."""
    rates = state_rates(State.from_array(y * scales), u, params, closed_loop=closed, anti_windup=anti_windup)
    return rates.to_array() / scales


def _scaled_field(segment_at, params, scales, closed_loop, anti_windup):
    """``field(seg, tau)``: the scaled vector field y -> f(t, y) / scales at local time tau
    of a segment; ``closed_loop`` None: the segment's own flag ``seg["closed"]`` says."""
    def field(seg, tau):
        def f(y):
            if closed_loop is None:
                return _scaled_rates_either_loop(y, segment_at(seg, tau), seg["closed"], params, scales,
                                                 anti_windup=anti_windup)
            return _scaled_rates(y, segment_at(seg, tau), params, scales, closed_loop=closed_loop,
                                 anti_windup=anti_windup)
        return f
    return field


def _substeps_scan(step, field, n_substeps, dtype):
    """``(y, carry, seg) -> (y, carry, iterations, converged)``: one segment in
    ``n_substeps`` equal steps (the inner scan)."""
    def sub_steps(y, carry, seg):
        h = seg["h"] / n_substeps

        def sub(c, j):
            y, k, iters, ok = c
            tau = j * h
            y, k, n_it, conv = step(y, k, lambda dtau: field(seg, tau + dtau), h)
            return (y, k, iters + n_it, ok * conv), None

        zero = jnp.zeros((), dtype)
        (y, carry, iters, ok), _ = jax.lax.scan(sub, (y, carry, zero, zero + 1.0),
                                                jnp.arange(n_substeps, dtype=dtype))
        return y, carry, iters, ok
    return sub_steps


def _guarded_substeps(step, field, max_substeps: int, dtype):
    """``(y, carry, seg) -> (y, carry, iterations, converged)``: a segment of
    `simulate_sequence` in its own ``seg["n"]`` equal sub-steps, h = segment / n, at
    tau = j h as in `simulate`: a scan over ``max_substeps`` sub-steps, each a
    `lax.cond` that steps while j < n and passes the state through after.

    Measured (a Jacobian of 6 tangents through three traces of 40, 20 and 100
    sub-steps a segment, CPU time on the 2-core machine): 88 ms a run and 4.4 s of XLA
    compile, against 105-111 ms and 8.8 s for an inner scan of gcd(n_i) = 20 sub-steps
    with each segment split into n_i / 20 outer iterations, and 107-111 ms and 5.8 s
    for a middle scan over chunks of 20 sub-steps with the cond per chunk. A single
    trace of 100 sub-steps a segment also runs faster with the cond (35 against 41 ms)
    than `simulate`'s unguarded inner scan."""
    one = jnp.ones((), dtype)

    def segment_steps(y, carry, seg):
        h = seg["h"] / seg["n"]

        def sub(c, j):
            y, k, iters, ok = c

            def run(y, k):
                tau = j * h
                return step(y, k, lambda dtau: field(seg, tau + dtau), h)

            def skip(y, k):
                return y, k, 0.0 * one, one

            y, k, n_it, conv = jax.lax.cond(j < seg["n"], run, skip, y, k)
            return (y, k, iters + n_it, ok * conv), None

        (y, carry, iters, ok), _ = jax.lax.scan(sub, (y, carry, 0.0 * one, one),
                                                jnp.arange(max_substeps, dtype=dtype))
        return y, carry, iters, ok
    return segment_steps


def _with_tangent(y0, k0):
    """y0 + 0 k0: the same value, with a tangent wherever k0 has one.

    The rest state may not depend on the differentiated parameters (a symbolic zero
    tangent), while the state inside the scan does: JAX's scan JVP and batching rules
    then trace each nested scan body twice to find that out (2^3 traces of the step for
    jacfwd). k0 depends on every parameter of the vector field."""
    return y0 + 0.0 * k0


def _sample_outputs(states: State, u: InputValues, du: InputValues, params: Params, *,
                    closed_loop, anti_windup: bool) -> dict:
    """The derived outputs at every sample (vmapped): X, x_v, Q, Q_e, velocity,
    acceleration, and the jerk by `jax.jvp` along the trajectory (MODEL.md section 3).

    ``closed_loop``: a static bool, or one bool per sample (a mixed `simulate_sequence`)."""
    if is_static_loop(closed_loop):
        return jax.vmap(lambda s, ui, dui: _outputs_at(s, ui, dui, params, closed_loop, anti_windup))(
            states, u, du)
    return jax.vmap(lambda s, ui, dui, c: _outputs_at(s, ui, dui, params, c, anti_windup))(
        states, u, du, jnp.asarray(closed_loop))


def _outputs_at(s: State, ui: InputValues, dui: InputValues, params: Params, closed_loop, anti_windup) -> dict:
    """`_sample_outputs` at one sample."""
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


def _trajectory(t, states: State, u: InputValues, out: dict, *, converged, newton_iterations) -> Trajectory:
    leaves = jax.tree_util.tree_leaves((states, out))
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in leaves]))
    return Trajectory(t=t, state=states, inputs=u, finite=finite, converged=converged,
                      newton_iterations=newton_iterations, **out)
