"""Several trials of several policies, in-process.

A study is a list of independent runs (:class:`RunSpec`: trial, seed, policy, parameters);
``study_runs`` lists them in the study's order (trial-major: trial t's policies in the
order given) and ``run_batch`` runs any list of them and returns the results in the list's
order. That list is the unit of work wherever a study is cut into pieces: a local study is
one batch, a task on a Dask cluster (``crn_hil.app.cluster``) another. The runs of a list
step together in the batched engine (``crn_hil.run.engine.run_batch``), each giving the
bytes it gives alone.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from crn_hil.rf.interference import InterferenceSource
from crn_hil.run import engine
from crn_hil.run.metrics import TrialResult
from crn_hil.scenario import Scenario
from crn_hil.seeding import trial_seed

SourceFor = Callable[[int, int], InterferenceSource]  # (trial, seed) -> the trial's source


@dataclass(frozen=True)
class RunSpec:
    """One run of a study: ``policy`` with ``params`` (as given; resolved by the run) on
    trial ``trial``, whose seed is ``seed``."""

    trial: int
    seed: int
    policy: str
    params: dict[str, Any] | None = None


def study_runs(
    policies: Sequence[str],
    trials: int,
    base_seed: int,
    params: dict[str, dict[str, Any]] | None = None,
) -> list[RunSpec]:
    """Every (trial, policy) run of a study, trial-major; trial t's seed is base + t."""
    params = params or {}
    return [
        RunSpec(t, trial_seed(base_seed, t), pid, params.get(pid))
        for t in range(trials)
        for pid in policies
    ]


def run_batch(
    scenario: Scenario,
    runs: Sequence[RunSpec],
    progress: Callable[[int], None] | None = None,
    source_for: SourceFor | None = None,
    batch: int | None = None,
) -> list[TrialResult]:
    """The results of ``runs`` (independent of each other), in their order.

    ``source_for(trial, seed)``: the trial's interference (default: synthesised from the
    seed), asked once for each stretch of consecutive runs of one trial and served to all
    of them (the engine makes each of its frames once), so a trial-major list asks once
    per trial. ``batch``: runs stepped together (default all, within the engine's memory
    bound; 1 = one after the other; the same bytes). ``progress`` gets 1 per frame."""
    inputs = []
    source, current = None, None
    for run in runs:
        if source_for is not None and run.trial != current:
            source, current = source_for(run.trial, run.seed), run.trial
        inputs.append(
            engine.RunInputs(scenario, run.policy, run.seed, run.trial, run.params, source)
        )
    return engine.run_batch(inputs, progress, batch)


def simulate_trials(
    scenario: Scenario,
    policies: Sequence[str],
    trials: int,
    base_seed: int,
    params: dict[str, dict[str, Any]] | None = None,
    progress: Callable[[int], None] | None = None,
    source_for: SourceFor | None = None,
    batch: int | None = None,
) -> list[TrialResult]:
    """Every (trial, policy) pair; trial t of every policy sees the same spectrum (seed + t).

    ``source_for(trial, seed)``: trial's interference, served to each of its policies
    (default: synthesised from the seed); ``batch`` as for ``run_batch``."""
    runs = study_runs(policies, trials, base_seed, params)
    return run_batch(scenario, runs, progress, source_for, batch)
