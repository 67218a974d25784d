"""Profiles and model comparison of one fit as one batch of executor tasks (issue 14):
better balanced over the workers than two batches (`ieha fit --profile ... --compare`)."""

from __future__ import annotations

import time
from typing import Callable, Sequence

from ..engine import Executor, SerialExecutor
from ..fit.tasks import FitSpec
from .comparison import VariantTask, comparison_line, comparisons, fit_variant, mechanisms_of
from .variant_comparison import DropTask, drop_tasks, fit_without, variant_comparisons
from .profile import (ChainTask, ProfileSettings, assemble_profiles, chain_tasks, check_names, profile_line,
                      walk_chain)

Progress = Callable[[str], None]


def profile_and_compare(result, names: Sequence[str] | None, compare_too: bool, *,
                        datasets: Sequence | None = None, executor: Executor | None = None,
                        settings: ProfileSettings = ProfileSettings(),
                        progress: Progress | None = None):
    """Profiles of ``names`` (none for an empty tuple) and, with ``compare_too``, the
    comparison, as one batch of executor tasks (better balanced than two). Returns
    (profiles, comparisons)."""
    names = check_names(result, names) if names != () else ()
    spec = FitSpec.of(result, datasets)
    chains = chain_tasks(spec, names, settings)
    variants = [VariantTask(spec, n) for n in (mechanisms_of(result) if compare_too else ())]
    drops = drop_tasks(result, spec) if compare_too else []
    ex = executor or SerialExecutor()
    say = progress or (lambda s: None)
    say(f"{len(chains)} profile chains, {len(variants)} models without a loss mechanism and {len(drops)} without a "
        f"mechanism variant on {ex.name} ({ex.workers} worker(s))")
    tasks = [*chains, *variants, *drops]
    started, ended = time.perf_counter(), []

    def finished(k: int, _result) -> None:
        ended.append(k)
        say(f"{len(ended)}/{len(tasks)} done: {task_label(tasks[k])} ({time.perf_counter() - started:.0f} s)")

    done = ex.map(run_task, tasks, on_done=finished)
    profiles = assemble_profiles(spec, chains, done[:len(chains)], settings)
    k = len(chains) + len(variants)
    comps = {**comparisons(done[len(chains):k]), **variant_comparisons(done[k:], result)}
    for p in profiles.values():
        say(profile_line(result, p))
    for c in comps.values():
        say(comparison_line(c))
    return profiles, comps


def task_label(task) -> str:
    """What a task of the batch is, in words (its progress line)."""
    if isinstance(task, ChainTask):
        return f"profile of {task.name}, {'up' if task.direction > 0 else 'down'}"
    return f"the model without {task.name}"


def run_task(task):
    """An executor task of either kind."""
    if isinstance(task, ChainTask):
        return walk_chain(task)
    return fit_without(task) if isinstance(task, DropTask) else fit_variant(task)
