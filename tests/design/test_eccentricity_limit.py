"""The limit on the barrel's eccentricity along a designed test (issue 25, item 2): the smooth
penalty `information.stop_penalty`, its place in the criterion, and the CLI's default."""

import argparse
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from identification.cli import design as cli_design
from identification.design.information import STOP_SHARPNESS, STOP_WEIGHT, stop_penalty

E_MAX = 0.45e-3


def test_the_penalty_is_nil_inside_the_limit_and_grows_beyond_it():
    inside = np.linspace(-0.9, 0.9, 201) * E_MAX
    assert float(stop_penalty(jnp.asarray(inside), E_MAX)) < 1e-6
    levels = [1.0, 1.01, 1.05, 1.1]
    values = [float(stop_penalty(jnp.asarray(np.r_[inside, [lv * E_MAX, -lv * E_MAX]]), E_MAX)) for lv in levels]
    assert all(b > a for a, b in zip(values, values[1:])), values
    # symmetric in the sign of E
    assert float(stop_penalty(jnp.asarray([1.05 * E_MAX]), E_MAX)) == pytest.approx(
        float(stop_penalty(jnp.asarray([-1.05 * E_MAX]), E_MAX)))
    # a test 1 % over on 1 % of its samples pays STOP_WEIGHT x (0.01 softplus(1))^2 / 100, as
    # STOP_WEIGHT's docstring says
    one_percent = np.r_[np.zeros(99), [1.01 * E_MAX]]
    expected = STOP_WEIGHT * (STOP_SHARPNESS * np.log1p(np.e)) ** 2 / 100
    assert float(stop_penalty(jnp.asarray(one_percent), E_MAX)) == pytest.approx(expected, rel=0.02)


def test_the_penalty_gradient_is_finite_and_matches_central_differences():
    jax.config.update("jax_enable_x64", True)
    rng = np.random.default_rng(3)
    # in units of the limit; a = 0 included (no NaN at |E| = 0), and points near the corner
    a = jnp.asarray(np.r_[0.0, 0.999, 1.004, rng.uniform(-1.1, 1.1, 40)])

    def f(v):
        return stop_penalty(v * E_MAX, E_MAX)

    g = np.asarray(jax.grad(f)(a))
    assert np.all(np.isfinite(g)) and g[0] == 0.0
    h = 1e-2 * STOP_SHARPNESS
    for i in range(a.shape[0]):
        d = np.zeros(a.shape[0])
        d[i] = h
        fd = (float(f(a + d)) - float(f(a - d))) / (2 * h)
        assert g[i] == pytest.approx(fd, rel=1e-3, abs=1e-6 * np.max(np.abs(g))), i


def _parse(argv):
    parser = argparse.ArgumentParser(prog="ieha")
    cli_design.add_parser(parser.add_subparsers())
    return parser.parse_args(["design", "--out", "x", *argv])


def test_the_cli_default_limit_is_a_margin_inside_the_end_stops_and_0_removes_it(tmp_path):
    from ieha_jax import Params

    args = _parse([])
    problem, *_ = cli_design.build_problem(args)
    assert problem.e_max == pytest.approx(cli_design.E_MAX_FRACTION * Params().E_max)
    assert problem.e_max < Params().E_max
    assert cli_design.build_problem(_parse(["--e-max-mm", "0.4"]))[0].e_max == pytest.approx(0.4e-3)
    assert cli_design.build_problem(_parse(["--e-max-mm", "0"]))[0].e_max is None


def test_a_negative_limit_is_refused_naming_the_option(capsys):
    with pytest.raises(SystemExit) as exc:
        _parse(["--e-max-mm", "-0.1"])
    assert exc.value.code == 2
    assert "--e-max-mm" in capsys.readouterr().err


def test_the_cli_defaults_are_the_settings_it_runs_with():
    """The descent options' defaults (DESCENT_DEFAULTS: what the help text states) are what
    the command passes to the descent when none is given."""
    args = _parse([])
    settings = cli_design.descent_settings(args)
    for name, value in cli_design.DESCENT_DEFAULTS.items():
        assert getattr(settings, name) == value, name
    given = cli_design.descent_settings(_parse(["--screen", "7", "--descent-draws", "1"]))
    assert (given.screen, given.descent_draws) == (7, 1)
    assert dataclasses.replace(given, screen=settings.screen, descent_draws=settings.descent_draws) == settings


def _study(peak_m, phase_peaks_m, e_max_m=0.48e-3):
    from types import SimpleNamespace as NS

    def pred(e):
        return NS(rel_stderr={"b_e": 0.02}, criterion=-7.8, e_peak=e, worst_rel_stderr=("b_e", 0.02))

    problem = NS(free=("b_e",), criterion="E", prior=NS(E_max=0.5e-3), e_max=e_max_m)
    return NS(problem=problem, prediction=pred(peak_m), references={},
              over_phases=tuple(pred(e) for e in phase_peaks_m))


@pytest.mark.parametrize("peak_mm, limit_mm, expected", [
    (0.532, 0.48, "32.0 um into its end stops"),
    (0.49, 0.48, "passes the limit on |E| (0.48 mm) by 10.0 um"),
    (0.47, 0.48, None),
    (0.49, None, None),
])
def test_the_table_says_when_the_design_passes_the_limit_or_the_stops(peak_mm, limit_mm, expected, capsys):
    from identification.cli.design import _print_table

    _print_table(_study(peak_mm * 1e-3, [0.4e-3, 0.45e-3], None if limit_mm is None else limit_mm * 1e-3))
    out = capsys.readouterr().out
    if expected is None:
        assert "note:" not in out
    else:
        assert expected in out
    assert "largest |E| 0.4 .. 0.45 mm" in out and "in the end stops at some angles" not in out


def test_the_table_says_when_another_shaft_angle_reaches_the_stops(capsys):
    from identification.cli.design import _print_table

    _print_table(_study(0.47e-3, [0.37e-3, 0.53e-3]))
    out = capsys.readouterr().out
    assert "note:" not in out and "0.37 .. 0.53 mm (in the end stops at some angles)" in out
