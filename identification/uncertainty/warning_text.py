"""The sentences of the residual checks (`diagnostics`): what each check that fired says,
and the remedy it offers, from the channel's entry ``e``; ``c`` is the channel's
`diagnostics.ChannelResiduals` (its file, channel and time)."""

from __future__ import annotations

from typing import Any


def _format_p(p: float) -> str:
    return "p < 1e-300" if p < 1e-300 else f"p = {p:.1g}"


def _format_z(z: float | None) -> str:
    if z is None:  # an infinite z (residuals without spread) is stored as null
        return "inf"
    return f"{z:.0f}" if abs(z) >= 10 else f"{z:.1f}"


def _where(c) -> str:
    return f"{c.file}, {c.channel}"


def _where_measured(e: dict[str, Any], why: str) -> str:
    """The note of a bias or correlation sentence when the start check moved the others on."""
    if not e.get("from_sample"):
        return ""
    return f" (on the trace from {1e3 * e['from_s']:.3g} ms on, {why})"


def _bias_sentence(c, e: dict[str, Any], unit: str) -> str:
    return (f"{_where(c)}: the residuals have a mean of {e['mean']:.3g} {unit} (z = {_format_z(e['mean_z'])})"
            f"{_where_measured(e, 'after its start misfit')}: a sensor offset? try --offsets {c.channel}")


GROSS_MISFIT_FACTOR = 5.0
"""Correlated residuals whose error-bar factor reaches this mean the fit does not follow the
trace at all, rather than a detail of the response it misses."""


def _correlation_sentence(c, e: dict[str, Any], unit: str) -> str:
    factor = e["error_bar_factor"]
    factor_text = f"{factor:.1f}" if factor is not None else "many"
    head = (f"{_where(c)}: the residuals are correlated (lag-1 autocorrelation {e['r1']:.2f}, Ljung-Box "
            f"{_format_p(e['corr_p'])})"
            f"{_where_measured(e, 'where the tail of its start misfit may still reach')}: ")
    if c.time is not None and "lag" in e.get("warned", ()):
        return head + f"a sensor lag misfits the whole trace: try --sensor-lag {c.channel} (see its lag warning)"
    if e.get("variants_found"):
        return head + (f"the model lacks a mechanism that the score tests find: try --mechanisms "
                       f"{','.join(e['variants_found'])} (see its warning)")
    if c.time is not None and (factor is None or factor >= GROSS_MISFIT_FACTOR) and not e.get("initial_state_fitted"):
        # A misfit this gross swamps the start and bias checks (the noise estimate absorbs it):
        # the causes that wreck a whole trace come first.
        return head + (f"the fit does not follow this trace (error bars optimistic by about {factor_text}x): a "
                       f"recording that starts after the test began wrecks the whole trace's fit: try "
                       f"--initial-state fit; a sensor offset can too (--offsets {c.channel})")
    tested = e.get("variants_tested") or ()
    covered = (f"; no mechanism variant covers it (the score tests of {', '.join(tested)} find none)" if tested
               else "")
    return head + (f"the model misses part of this response, and the error bars are optimistic by a factor of "
                   f"about {factor_text}{covered}; no flag fixes this: compare the fitted and measured curves in "
                   f"the report")


def _outlier_sentence(c, e: dict[str, Any], unit: str) -> str:
    count = e["n_outliers"]
    what = "residual lies" if count == 1 else "residuals lie"
    return (f"{_where(c)}: {count} {what} beyond {e['outlier_sigmas']:.2g} sigma "
            f"({e['outlier_sigmas'] * e['scale']:.3g} {unit}), the "
            f"largest at {e['max_deviation_sigma']:.0f} sigma: spikes in the recording? try --loss huber")


def _start_sentence(c, e: dict[str, Any], unit: str) -> str:
    return (f"{_where(c)}: the first {1e3 * e['start_window_s']:.3g} ms of the trace misfit "
            f"{e['start_rms_ratio']:.2g} times the rest's noise (RMS, {_format_p(e['start_p'])}): did the "
            f"recording start after the test? try --initial-state fit (this early misfit also biases and "
            f"correlates the residuals of the whole trace; the other checks looked at it from "
            f"{1e3 * e['from_s']:.3g} ms on)")


def _lag_sentence(c, e: dict[str, Any], unit: str) -> str:
    return (f"{_where(c)}: the column reads like the fitted curve through a first-order lag of about "
            f"{1e3 * e['lag_s']:.2g} ms (the lag divides the residuals' sum of squares by {e['lag_gain']:.3g}, "
            f"{_format_p(e['lag_p'])}), as a transducer or its anti-alias filter lags; a late start would misfit "
            f"the start only, spikes isolated samples (the other checks looked at the residuals with this lag "
            f"taken out): try --sensor-lag {c.channel}")


SENTENCES = {"bias": _bias_sentence, "correlation": _correlation_sentence, "outliers": _outlier_sentence,
              "start": _start_sentence, "lag": _lag_sentence}


DEFERRED_REMEDY = {"bias": "offset (--offsets)", "start": "late-start (--initial-state fit)",
                   "lag": "sensor-lag (--sensor-lag)", "outliers": "spike (--loss huber)"}


def misfit_sentence(c, e: dict[str, Any], unit: str, correlated: bool) -> str:
    """A channel's one sentence where the score tests found a missing mechanism: the
    correlation sentence (which names it; the lag's own sentence is among the deferred),
    and the other checks that fired, deferred."""
    found = ",".join(e["variants_found"])
    head = (_correlation_sentence(c, {**e, "warned": ["correlation"]}, unit) if correlated else
            f"{_where(c)}: the model lacks a mechanism that the score tests find: try --mechanisms {found} "
            "(see its warning)")
    if not e["deferred"]:
        return head
    checks = ", ".join(DEFERRED_REMEDY[k] for k in e["deferred"])
    several = len(e["deferred"]) > 1
    return head + (f"; the {checks} check{'s' if several else ''} fired too, but a model that misfits biases "
                   f"{'them' if several else 'it'}: look again after --mechanisms {found}")
