"""Simulator benchmark (issue 2, item 7): ieha-jax against scipy Radau, side by side.

    python experiments/benchmarks/bench_simulate.py [--quick]

Scenario: the seed's Fig. 5 (X = 0.5 mm sin(2 pi t / 50 ms), F_c = 40 kg g sin(2 pi t /
100 ms), 3000 rpm), 0.2 s, dt = 1e-5 s (20,000 steps), output every 0.1 ms.

Printed in one run:
* compile time and jitted forward time of ieha-jax, with the default scheme (sdirk2,
  order 2) and the fourth-order one (esdirk4), both at dt = 1e-5, with the simulation
  loops compiled natively (`ieha_jax.use_compiled_loops`, called first thing here as
  in the ``ieha`` command), and, for sdirk2, the same run in a fresh interpreter with
  XLA's default loop runtime;
* scipy's Radau on the same equations (tests/reference_numpy.py, numpy right-hand
  side) over a grid of rtol, and for each of our schemes the Radau time at matching
  accuracy, two ways: interpolated (log-log) to exactly our error, and the loosest
  grid rtol whose error is no larger than ours (errors are max |.|/range of Y, P_v
  and E against Radau at rtol = 1e-10); and the ratios of wall times;
* the cost of `jax.grad` of a scalar loss over the 6 unknowns, and of `jax.jacfwd`,
  in multiples of one forward run;
* the throughput of `vmap` over 64 parameter sets against 64 single runs.
Timings are the best of several repeats (the machine is shared and noisy).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import ieha_jax.runtime

ieha_jax.runtime.use_compiled_loops()  # before JAX's first computation (ieha_jax.runtime)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "tests"))
from reference_numpy import NumpyIEHA, constant_speed  # noqa: E402

from ieha_jax import RPM, UNKNOWN_PARAMS, Params, PiecewiseLinearInputs, simulate  # noqa: E402

OMEGA = 3000 * RPM
DT = 1e-5
METHODS = ("sdirk2", "esdirk4")
"""The default scheme and the fourth-order one (`ieha_jax.integrate`)."""


def best_of(fn, repeats):
    times = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return min(times), out


def rel_err(a, b):
    return max(float(np.max(np.abs(a[k] - b[k])) / np.ptp(b[k])) for k in ("Y", "P_v", "E"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats and rtols (a smoke run)")
    args = ap.parse_args(argv)
    reps = 2 if args.quick else 5

    t = np.linspace(0.0, 0.2, 2001)
    Xf = lambda tt: 5e-4 * np.sin(2 * np.pi * tt / 0.05)  # noqa: E731
    Ff = lambda tt: 40 * 9.81 * np.sin(2 * np.pi * tt / 0.1)  # noqa: E731
    u = PiecewiseLinearInputs.open_loop(jnp.asarray(t), jnp.asarray(Xf(t)), jnp.asarray(Ff(t)), OMEGA)
    # The reference sees the same piecewise linear inputs as the simulator.
    om, th = constant_speed(OMEGA)
    ref_model = NumpyIEHA(X=lambda tt: np.interp(tt, t, Xf(t)), F_c=lambda tt: np.interp(tt, t, Ff(t)),
                          omega=om, theta=th)

    p0 = Params()
    runs = {}
    for method in METHODS:
        print(f"== ieha-jax {method}: Fig. 5 scenario, 0.2 s, dt = 1e-5 s (20,000 steps) ==", flush=True)
        fwd = jax.jit(lambda p, m=method: simulate(u, p, dt=DT, method=m))
        t0 = time.perf_counter()
        compiled = fwd.lower(p0).compile()
        compile_s = time.perf_counter() - t0
        fwd_s, traj = best_of(lambda: compiled(p0), reps)
        st = traj.state
        runs[method] = dict(compile_s=compile_s, fwd_s=fwd_s,
                            states={"Y": np.asarray(st.Y), "P_v": np.asarray(st.P_v), "E": np.asarray(st.E)},
                            iters=float(traj.newton_iterations) / 20000, converged=bool(traj.converged))
        print(f"compile {compile_s:.2f} s, forward {1e3 * fwd_s:.1f} ms, "
              f"{runs[method]['iters']:.2f} chord iterations a step, converged {bool(traj.converged)}", flush=True)

    print("== ieha-jax sdirk2 with XLA's default loop runtime (no use_compiled_loops; fresh interpreter) ==",
          flush=True)
    default_fwd_s, default_compile_s = default_runtime_forward(reps)
    print(f"compile {default_compile_s:.2f} s, forward {1e3 * default_fwd_s:.1f} ms", flush=True)

    print("== scipy Radau (numpy right-hand side) ==", flush=True)
    t0 = time.perf_counter()
    sol = ref_model.solve(t, rtol=1e-10, atol_scale=1e-10)
    tight_s = time.perf_counter() - t0
    tight = {"E": sol.y[0], "Y": sol.y[3], "P_v": sol.y[5]}
    for method, r in runs.items():
        r["err"] = rel_err(r["states"], tight)
        print(f"reference Radau rtol=1e-10: {tight_s:.1f} s; {method} error vs it: {r['err']:.2e} of range",
              flush=True)
    rows = []
    grid = [1e-5, 1e-6, 1e-7] if args.quick else [1e-4, 3e-5, 1e-5, 3e-6, 1e-6, 3e-7, 1e-7, 3e-8, 1e-8]
    for rtol in grid:
        t0 = time.perf_counter()
        s = ref_model.solve(t, rtol=rtol, atol_scale=rtol)
        el = time.perf_counter() - t0
        err = rel_err({"E": s.y[0], "Y": s.y[3], "P_v": s.y[5]}, tight)
        rows.append((rtol, el, err, s.nfev))
        print(f"  Radau rtol={rtol:.0e}: {el:7.2f} s, {s.nfev:7d} f-evals, error {err:.2e}", flush=True)
    for r in runs.values():
        r["match"], r["equal_s"] = matching_radau(rows, r["err"])

    print("== derivatives (loss over the 6 unknowns, log-parameters) ==", flush=True)
    x0 = jnp.log(jnp.array([getattr(p0, n) for n in UNKNOWN_PARAMS]))

    def loss(x):
        p = p0.replace(**{n: jnp.exp(v) for n, v in zip(UNKNOWN_PARAMS, x)})
        s_ = simulate(u, p, dt=DT).state
        return jnp.mean((s_.Y / 1e-3) ** 2) + jnp.mean((s_.P_v / 1e5) ** 2) + jnp.mean((s_.E / 1e-4) ** 2)

    loss_j = jax.jit(loss).lower(x0).compile()
    grad_j = jax.jit(jax.grad(loss)).lower(x0).compile()
    jac_j = jax.jit(jax.jacfwd(loss)).lower(x0).compile()
    loss_s, _ = best_of(lambda: loss_j(x0), reps)
    grad_s, _ = best_of(lambda: grad_j(x0), reps)
    jac_s, _ = best_of(lambda: jac_j(x0), reps)

    print("== vmap over 64 parameter sets ==", flush=True)
    n = 64
    cds = jnp.linspace(0.5, 0.75, n)
    batched = jax.jit(jax.vmap(lambda c: simulate(u, p0.replace(C_d=c), dt=DT).state.Y[-1]))
    batched_c = batched.lower(cds).compile()
    vmap_s, _ = best_of(lambda: batched_c(cds), max(1, reps // 2))
    single = jax.jit(lambda c: simulate(u, p0.replace(C_d=c), dt=DT).state.Y[-1]).lower(cds[0]).compile()
    t0 = time.perf_counter()
    for c in cds:
        single(c).block_until_ready()
    singles_s = time.perf_counter() - t0

    print()
    print("| quantity | ieha-jax | comparator | ratio | target |")
    print("|---|---|---|---|---|")
    for method, r in runs.items():
        m = r["match"]
        print(f"| forward {method}, Fig. 5 0.2 s | {1e3 * r['fwd_s']:.0f} ms (error {r['err']:.1e}) | Radau at "
              f"equal error (interpolated): {r['equal_s']:.2f} s | {r['equal_s'] / r['fwd_s']:.0f}x faster | >= 100x |")
        print(f"| forward {method}, Fig. 5 0.2 s | {1e3 * r['fwd_s']:.0f} ms (error {r['err']:.1e}) | loosest "
              f"Radau no less accurate, rtol={m[0]:.0e}: {m[1]:.2f} s (error {m[2]:.1e}) | {m[1] / r['fwd_s']:.0f}x "
              f"faster | >= 100x |")
    d = runs[METHODS[0]]
    print(f"| forward {METHODS[0]}, compiled loops vs XLA's default runtime | {1e3 * d['fwd_s']:.0f} ms | "
          f"{1e3 * default_fwd_s:.0f} ms (compile {default_compile_s:.1f} s) | "
          f"{default_fwd_s / d['fwd_s']:.1f}x faster | |")
    print(f"| forward {METHODS[0]} vs Radau rtol=1e-10 | {1e3 * d['fwd_s']:.0f} ms | {tight_s:.1f} s | "
          f"{tight_s / d['fwd_s']:.0f}x | |")
    for method, r in runs.items():
        print(f"| compile {method} | {r['compile_s']:.1f} s | - | - | < 10 s |")
    print(f"| grad (6 params) | {1e3 * grad_s:.0f} ms | forward {1e3 * loss_s:.0f} ms | {grad_s / loss_s:.1f}x forward | <= 5x |")
    print(f"| jacfwd (6 params) | {1e3 * jac_s:.0f} ms | forward {1e3 * loss_s:.0f} ms | {jac_s / loss_s:.1f}x forward | |")
    print(f"| 64 parameter sets | vmap {vmap_s:.2f} s | 64 single runs {singles_s:.2f} s | "
          f"{singles_s / vmap_s:.2f}x throughput | |")


DEFAULT_RUNTIME_SCRIPT = """
import sys, time, json
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
from ieha_jax import RPM, Params, PiecewiseLinearInputs, simulate
t = np.linspace(0.0, 0.2, 2001)
u = PiecewiseLinearInputs.open_loop(jnp.asarray(t), jnp.asarray(5e-4 * np.sin(2 * np.pi * t / 0.05)),
                                    jnp.asarray(40 * 9.81 * np.sin(2 * np.pi * t / 0.1)), 3000 * RPM)
t0 = time.perf_counter()
c = jax.jit(lambda p: simulate(u, p, dt=1e-5)).lower(Params()).compile()
compile_s = time.perf_counter() - t0
jax.block_until_ready(c(Params()))
times = []
for _ in range(int(sys.argv[1])):
    t0 = time.perf_counter()
    jax.block_until_ready(c(Params()))
    times.append(time.perf_counter() - t0)
print(json.dumps([min(times), compile_s]))
"""


def default_runtime_forward(reps):
    """(forward s, compile s) of the Fig. 5 run in a fresh interpreter whose XLA keeps
    its default loop runtime: what `jax.jit(simulate)` costs without
    `ieha_jax.use_compiled_loops` at the program's start."""
    import json
    import subprocess

    env = dict(os.environ)
    env["XLA_FLAGS"] = ieha_jax.runtime.xla_flags_without_compiled_loops(env.get("XLA_FLAGS", ""))
    out = subprocess.run([sys.executable, "-c", DEFAULT_RUNTIME_SCRIPT, str(reps)], env=env,
                         capture_output=True, text=True, check=True, timeout=600)
    fwd_s, compile_s = json.loads(out.stdout.strip().splitlines()[-1])
    return fwd_s, compile_s


def matching_radau(rows, err):
    """Radau at matching accuracy for a simulation error ``err``.

    Returns the loosest row (rtol, seconds, error, nfev) whose error is no larger than
    ``err``, and the Radau time at exactly ``err``, interpolated log-log between the two
    rows that bracket it (the fairer comparator: the grid row may be more accurate than
    needed)."""
    ok = [r for r in rows if r[2] <= err]
    match = max(ok, key=lambda r: r[0]) if ok else min(rows, key=lambda r: r[2])
    by_err = sorted(rows, key=lambda r: r[2])
    for lo, hi in zip(by_err, by_err[1:]):  # lo is more accurate (smaller error)
        if lo[2] <= err <= hi[2]:
            w = np.log(hi[2] / err) / np.log(hi[2] / lo[2])
            return match, float(np.exp(np.log(hi[1]) + w * (np.log(lo[1]) - np.log(hi[1]))))
    return match, match[1]


if __name__ == "__main__":
    main()
