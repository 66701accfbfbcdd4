"""Several trials of several policies, in-process."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from crn_hil.rf.interference import InterferenceSource
from crn_hil.run.engine import RunInputs, run_batch
from crn_hil.run.metrics import TrialResult
from crn_hil.scenario import Scenario
from crn_hil.seeding import trial_seed


def simulate_trials(
    scenario: Scenario,
    policies: Sequence[str],
    trials: int,
    base_seed: int,
    params: dict[str, dict[str, Any]] | None = None,
    progress: Callable[[int], None] | None = None,
    source_for: Callable[[int, int], InterferenceSource] | None = None,
    batch: int | None = None,
) -> list[TrialResult]:
    """Every (trial, policy) pair; trial t of every policy sees the same spectrum (seed + t).

    ``source_for(trial, seed)``: trial's interference, served to each of its policies
    (default: synthesised from the seed). The runs step together in the batched engine
    (``batch`` at a time, default all within its memory bound; 1 = one after the other);
    the results are in (trial, policy) order either way, and the same bytes."""
    params = params or {}
    runs = []
    for t in range(trials):
        seed = trial_seed(base_seed, t)
        source = None if source_for is None else source_for(t, seed)
        runs += [RunInputs(scenario, pid, seed, t, params.get(pid), source) for pid in policies]
    return run_batch(runs, progress, batch)
