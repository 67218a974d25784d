"""Which test to hand back, and by how much it beats the standard ones (issue 39, items 3-4).

Every candidate (the descent's result, the screened start, each reference family's best
setting) is first held to the limit on |E| (`eccentricity.scale_to_limit`), then judged on
what the descent minimises: the mean score (the criterion plus the eccentricity penalty,
`information.Prediction.score`) over the prior at shaft angle 0 and the descent's draws at
theirs (`optimize.judged_points`). The handed-back test is the admissible candidate of
lowest mean score (`choose`), so it is never worse than the best reference on that
criterion, whoever produced it; where a reference wins, it is handed back and named.

The gain in words (`gain`): the ratio of the largest relative standard error (its mean
over the same points) of the handed-back test to the best reference's, and what it means
in bench time: a test whose standard errors are r times another's gives that one's
precision in r^2 of its duration, *if* the standard errors fall as 1/sqrt(duration)
(information growing in proportion to the test's length; the --with files' fixed
information makes this optimistic for a short test). Numerics and sentences; nothing prints.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .eccentricity import LimitCheck
from .information import DesignProblem, Prediction, predict

FAMILY_NAMES = {"step+sine": "step + sine", "chirp": "chirp", "prbs": "PRBS", "multisine": "multisine"}


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One test judged for hand-back: its signals (X [m], F_c [N]), its limit check and its
    mean score and largest relative standard error over the judged points."""

    label: str
    kind: str
    """"design" (the descent's result), "screen" (the screened start) or "reference"."""
    x: np.ndarray
    fc: np.ndarray
    limit: LimitCheck | None
    """None: no limit on |E| (every candidate is admissible)."""
    mean_score: float
    mean_worst_rel_stderr: float
    family: str | None = None
    predictions: tuple[Prediction, ...] = ()

    @property
    def admissible(self) -> bool:
        return self.limit is None or self.limit.within

    @property
    def level(self) -> float:
        return 1.0 if self.limit is None else self.limit.level

    def describe(self) -> str:
        """The test in words: "the chirp at 0.9 of full level", "the design"."""
        if self.kind == "reference":
            name = FAMILY_NAMES.get(self.family, self.family)
            return f"the {name}" + ("" if self.level >= 1.0 else f" at {self.level:.2g} of full level")
        if self.kind == "screen":
            return f"the screened start ({self.label})" + (
                "" if self.level >= 1.0 else f" at {self.level:.2g} of its X")
        return "the design" + ("" if self.level >= 1.0 else f" (X scaled to {self.level:.3g} to keep the limit)")

    def as_dict(self) -> dict:
        return {"label": self.label, "kind": self.kind, "family": self.family, "x_level": self.level,
                "mean_score": self.mean_score, "mean_largest_rel_stderr": self.mean_worst_rel_stderr,
                "admissible": self.admissible, "limit": None if self.limit is None else self.limit.as_dict()}


def judge(problem: DesignProblem, label: str, kind: str, x, fc, points, info_fn, limit: LimitCheck | None,
          family: str | None = None) -> Candidate:
    """The candidate's mean score and mean largest relative stderr over ``points``
    ((coordinates, shaft angle) pairs, `optimize.judged_points`), by forward mode."""
    x, fc = np.asarray(x, float), np.asarray(fc, float)
    preds = tuple(predict(problem, x, fc, info_fn=info_fn, u=u, theta0=float(th)) for u, th in points)
    return Candidate(label, kind, x, fc, limit, float(np.mean([p.score for p in preds])),
                     float(np.mean([p.worst_rel_stderr[1] for p in preds])), family, preds)


def choose(candidates) -> Candidate:
    """The admissible candidate of lowest mean score (all of them if none is admissible;
    ties go to the earlier one: the design is listed first)."""
    pool = [c for c in candidates if c.admissible and np.isfinite(c.mean_score)] or \
        [c for c in candidates if np.isfinite(c.mean_score)]
    if not pool:
        raise FloatingPointError("no candidate test has a finite criterion (the simulation failed)")
    return min(pool, key=lambda c: c.mean_score)


def best_reference(candidates) -> Candidate | None:
    refs = [c for c in candidates if c.kind == "reference" and c.admissible and np.isfinite(c.mean_score)]
    return min(refs, key=lambda c: c.mean_score) if refs else None


def gain(chosen: Candidate, candidates, n_points: int, drawn: bool = True) -> dict:
    """The handed-back test against the best reference (`_gain`), its sentence capitalised."""
    out = _gain(chosen, candidates, n_points, drawn)
    out["sentence"] = out["sentence"][:1].upper() + out["sentence"][1:]
    return out


def _gain(chosen: Candidate, candidates, n_points: int, drawn: bool) -> dict:
    """The handed-back test against the best reference, in numbers and in words (module
    docstring): ``ratio`` (largest relative stderr, mean over the points, chosen / best
    reference), ``duration_factor`` (ratio^2), ``winner`` and ``sentence``; ``drawn``:
    whether the points besides the prior are draws from its covariance (else the prior at
    other shaft angles)."""
    ref = best_reference(candidates)
    design = next((c for c in candidates if c.kind == "design"), None)
    other = "draws from its covariance, each at its own shaft angle" if drawn else "more shaft angles"
    where = "the prior at angle 0" + (f" and {n_points - 1} {other}" if n_points > 1 else "")
    out = {"winner": chosen.label, "winner_kind": chosen.kind, "winner_words": chosen.describe(),
           "best_reference": None if ref is None else ref.label, "ratio": None, "duration_factor": None,
           "assumption": "the standard error falls as 1/sqrt(duration)", "over": where}
    if ref is None:
        out["sentence"] = f"{chosen.describe()} is the best test found (no reference keeps the limit)."
        return out
    ratio = chosen.mean_worst_rel_stderr / ref.mean_worst_rel_stderr
    out.update(ratio=ratio, duration_factor=ratio ** 2)
    ref_name = FAMILY_NAMES.get(ref.family, ref.family)
    if chosen.kind == "reference":
        tail = ""
        if design is not None and np.isfinite(design.mean_score):
            r_d = design.mean_worst_rel_stderr / ref.mean_worst_rel_stderr
            tail = (f"; the descent's design scored {design.mean_score:.4g} against its {chosen.mean_score:.4g}"
                    f" (largest relative standard error {r_d:.3g}x)")
        out["sentence"] = (f"{chosen.describe()} is the best test found, and it is handed back as the design "
                           f"(the mean score over {where}{tail}).")
        return out
    out["sentence"] = (f"{chosen.describe()} is the best test found: its largest relative standard error is "
                       f"{ratio:.3g}x the best reference's ({ref.describe()}; mean over {where}), the same "
                       f"precision as the {ref_name} in {ratio ** 2:.2g}x its duration (reading the standard "
                       f"error as falling as 1/sqrt(duration)).")
    return out
