"""ieha_jax.runtime: the XLA flag that compiles the simulation loops natively.

conftest.py turns it on for the whole test run, so every other test exercises the
natively compiled loops; here the flag's bookkeeping is checked, and the results
against XLA's default runtime, computed in a fresh interpreter without the flag.
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from ieha_jax.runtime import (SMALL_WHILE_LOOP_BYTES, use_compiled_loops, xla_flags_with_compiled_loops,
                              xla_flags_without_compiled_loops)

OPTION = "xla_cpu_small_while_loop_byte_threshold"


def test_flag_added_to_empty_and_other_flags():
    assert xla_flags_with_compiled_loops("") == f"--xla_backend_extra_options={OPTION}={SMALL_WHILE_LOOP_BYTES}"
    assert xla_flags_with_compiled_loops("--xla_foo=1", 5) == f"--xla_foo=1 --xla_backend_extra_options={OPTION}=5"


def test_flag_joins_existing_extra_options():
    # One --xla_backend_extra_options with both entries, not a second flag.
    out = xla_flags_with_compiled_loops("--xla_backend_extra_options=xla_cpu_disable_slp_vectorizer --xla_bar=2", 7)
    assert out == f"--xla_backend_extra_options=xla_cpu_disable_slp_vectorizer,{OPTION}=7 --xla_bar=2"
    assert out.count("--xla_backend_extra_options") == 1


def test_flag_goes_inside_quotes_and_leaves_other_flags_alone():
    # XLA ignores what follows a closing quote, so the entry must go inside it; other
    # flags keep their exact spelling (spaces inside quotes included).
    out = xla_flags_with_compiled_loops('--xla_backend_extra_options="a,b" --xla_dump_to="/tmp/x  y"', 7)
    assert out == f'--xla_backend_extra_options="a,b,{OPTION}=7" --xla_dump_to="/tmp/x  y"'


def test_users_threshold_is_kept():
    flags = f"--xla_backend_extra_options={OPTION}=123"
    assert xla_flags_with_compiled_loops(flags) == flags


def test_the_test_run_uses_compiled_loops():
    # conftest.py set it before JAX started: asking again is a no-op that says yes.
    assert OPTION in os.environ.get("XLA_FLAGS", "")
    assert use_compiled_loops() is True


def test_flag_removed_keeps_other_options():
    # The inverse, for runs with XLA's default loop runtime: other entries and flags stay.
    for flags in ("--xla_foo=1", '--xla_backend_extra_options="a,b" --xla_dump_to="/tmp/x  y"',
                  "--xla_backend_extra_options=a --xla_bar=2", ""):
        assert xla_flags_without_compiled_loops(xla_flags_with_compiled_loops(flags)) == flags
    assert xla_flags_without_compiled_loops(f"--xla_backend_extra_options={OPTION}=5,c") == \
        "--xla_backend_extra_options=c"


def _run(code, xla_flags=None):
    env = dict(os.environ)
    env["XLA_FLAGS"] = xla_flags_without_compiled_loops(env.get("XLA_FLAGS", "")) if xla_flags is None else xla_flags
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return out


def test_late_call_warns_and_leaves_environment():
    out = _run("""
        import os, warnings
        import jax.numpy as jnp
        import ieha_jax
        jnp.ones(2).sum().block_until_ready()  # JAX's backend has started
        before = os.environ.get("XLA_FLAGS", "")
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            ok = ieha_jax.use_compiled_loops()
        print(ok, os.environ.get("XLA_FLAGS", "") == before, any("after JAX started" in str(x.message) for x in w))
    """)
    assert out.stdout.split() == ["False", "True", "True"]


def test_early_call_sets_flag():
    out = _run("""
        import os
        import ieha_jax
        print(ieha_jax.use_compiled_loops(), os.environ["XLA_FLAGS"])
    """)
    ok, flags = out.stdout.split(maxsplit=1)
    assert ok == "True" and f"{OPTION}={SMALL_WHILE_LOOP_BYTES}" in flags


SCENARIO = """
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
from ieha_jax import RPM, Params, PiecewiseLinearInputs, simulate
t = np.linspace(0.0, 0.02, 201)
u = PiecewiseLinearInputs.open_loop(jnp.asarray(t), jnp.asarray(5e-4 * np.sin(2 * np.pi * t / 0.05)),
                                    jnp.asarray(40 * 9.81 * np.sin(2 * np.pi * t / 0.1)), 3000 * RPM)
def loss(c_d):
    s = simulate(u, Params(C_d=c_d), dt=1e-5).state
    return jnp.mean((s.P_v / 1e5) ** 2) + jnp.mean((s.E / 1e-4) ** 2)
compiled = jax.jit(lambda p: simulate(u, p, dt=1e-5)).lower(Params()).compile()
traj = compiled(Params())
# XLA marks a while loop it compiles natively (a "small call") in the compiled program.
native_loops = 'xla_cpu_small_call="true"' in compiled.as_text()
"""
GRADIENT = """
value, grad = jax.jit(jax.value_and_grad(loss))(0.62)
"""


@pytest.mark.slow
def test_flag_takes_effect_in_quoted_extra_options():
    # The flag merged into a user's quoted extra options must still reach XLA (the
    # simulation's program alone: its gradient's compile took half of this test's minute).
    flags = xla_flags_with_compiled_loops('--xla_backend_extra_options="xla_cpu_disable_slp_vectorizer"')
    out = _run(SCENARIO + "\nprint(native_loops)", xla_flags=flags)
    assert out.stdout.split()[-1] == "True"


@pytest.mark.slow
def test_compiled_loops_agree_with_xla_default():
    # The same scenario with XLA's default (thunk) runtime in a fresh interpreter, and
    # with the natively compiled loops here: the same arithmetic in another order, so
    # equal to rounding (~1e-13 relative measured), far below the 1e-8 Newton tolerance.
    out = _run(SCENARIO + GRADIENT + textwrap.dedent("""
        import json
        print(json.dumps({"Y": np.asarray(traj.state.Y).tolist(), "P_v": np.asarray(traj.state.P_v).tolist(),
                          "iters": float(traj.newton_iterations), "value": float(value), "grad": float(grad),
                          "native_loops": native_loops}))
    """))
    ref = json.loads(out.stdout.strip().splitlines()[-1])
    scope = {}
    exec(SCENARIO + GRADIENT, scope)
    traj, value, grad = scope["traj"], scope["value"], scope["grad"]
    # The two runs really differ in how XLA compiled the loops (not both default).
    assert scope["native_loops"] and not ref["native_loops"]
    for key in ("Y", "P_v"):
        a, b = np.asarray(getattr(traj.state, key)), np.asarray(ref[key])
        assert np.max(np.abs(a - b)) <= 1e-10 * np.ptp(b), key
    assert float(traj.newton_iterations) == ref["iters"]
    np.testing.assert_allclose(float(value), ref["value"], rtol=1e-10)
    np.testing.assert_allclose(float(grad), ref["grad"], rtol=1e-8)


def test_importing_the_command_does_not_start_jax():
    # `ieha` sets the flag in main(), after its imports and argument parsing: that only
    # works while nothing imported starts JAX's backend (a module-level jnp array would).
    out = _run("""
        import identification.cli as cli
        cli.build_parser()
        from jax._src import xla_bridge
        print(xla_bridge.backends_are_initialized())
    """)
    assert out.stdout.split() == ["False"]
