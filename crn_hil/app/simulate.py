"""Simulate: trials of policies in-process (no bus, no recording) and their summary.

``plan_simulation`` checks the inputs of a plain run (scenario, policy ids or "all",
parameters), ``plan_study`` those of a study recipe with command-line overrides; both give
a :class:`Simulation` that ``run_simulation`` runs into a summary document. Nothing runs
or is written before every input is checked. With captured interference (``--interference``
or the study's ``interference``) each trial's tape comes from the capture, calibrated on
that trial's geometry, and is served to each policy of the trial in turn. Given a
``ClusterSpec`` (``--scheduler``), the runs go to a Dask cluster in batches and come back
as the same summary.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from crn_hil.app.interference import (
    META_KEY,
    open_interference,
    run_on_workers,
    summary_record,
)
from crn_hil.errors import PolicyError
from crn_hil.policies import get_spec, policy_ids, resolve_params
from crn_hil.run.simulation import study_runs
from crn_hil.run.summary import build_summary, check_summary_path, write_summary
from crn_hil.scenario import Scenario
from crn_hil.study.recipe import Study, load_study, merge_params
from crn_hil.study.tables import (
    POLICY_HEADERS,
    format_table,
    policy_rows,
    study_headers,
    study_rows,
)

if TYPE_CHECKING:
    from crn_hil.app.cluster_tasks import ClusterSpec
    from crn_hil.io.sigmf_files.interference import OpenedCaptures
    from crn_hil.rf.capture_spec import CaptureSpec

SETTLE_FRAME = 150  # the study table's "after convergence" error columns start here


@dataclass(frozen=True)
class Simulation:
    """A checked simulation: what runs, and where its summary goes."""

    scenario: Scenario
    policies: list[str]
    trials: int
    seed: int
    params: dict[str, dict[str, Any]]  # as given, per policy (resolved when run)
    summary_json: str | Path | None = None
    study: Study | None = None
    force: bool = False  # overwrite an existing summary_json
    inputs: tuple[Path, ...] = ()  # files read (a summary may not replace one)
    interference: OpenedCaptures | None = None  # the captures, opened and checked


def _checked(sim: Simulation) -> Simulation:
    for pid in sim.policies:
        get_spec(pid)
    for pid, values in sim.params.items():
        get_spec(pid)
        resolve_params(pid, values)
    check_summary_path(sim.summary_json, force=sim.force, inputs=sim.inputs)
    return sim


def plan_simulation(
    scenario: Scenario,
    policies: Sequence[str],
    trials: int,
    seed: int,
    params: dict[str, dict[str, Any]],
    summary_json: str | Path | None = None,
    interference: CaptureSpec | None = None,
    *,
    force: bool = False,
    inputs: Sequence[Path | None] = (),
) -> Simulation:
    """A plain run; no policies or "all" among them means every registered policy.
    ``inputs``: the files read (the scenario), which the summary may not replace."""
    ids = list(policies) or ["all"]
    if "all" in ids:
        ids = policy_ids()
    files = tuple(p for p in inputs if p is not None)
    files += interference.input_files() if interference is not None else ()
    sim = _checked(
        Simulation(scenario, ids, trials, seed, params, summary_json, force=force, inputs=files)
    )
    return replace(sim, interference=open_interference(interference, scenario))


def plan_study(
    study_file: str | Path,
    *,
    frames: int | None = None,
    trials: int | None = None,
    seed: int | None = None,
    params: dict[str, dict[str, Any]] | None = None,
    summary_json: str | Path | None = None,
    force: bool = False,
) -> Simulation:
    """A study recipe's run; every argument given overrides the recipe's value."""
    study = load_study(study_file)
    scenario = study.scenario if frames is None else study.scenario.with_frames(frames)
    inter = study.interference
    sim = _checked(
        Simulation(
            scenario,
            list(study.policies),
            study.trials if trials is None else trials,
            study.seed if seed is None else seed,
            merge_params(study.params, params or {}),
            summary_json or study.summary_json,
            study,
            force=force,
            inputs=(Path(study_file), *(inter.input_files() if inter else ())),
        )
    )
    return replace(sim, interference=open_interference(inter, scenario))


def refuse_study_with(
    scenario_spec: str | None, policies: Sequence[str], interference: CaptureSpec | None = None
) -> None:
    """A study sets the scenario, the policies and the interference: giving them too is an
    error."""
    if scenario_spec is not None or policies or interference is not None:
        raise PolicyError(
            "--study sets the scenario, the policies and the interference: drop "
            "--scenario/--policy/--interference (or edit the study file)"
        )


def run_simulation(
    sim: Simulation,
    progress: Callable[[int], None] | None = None,
    cluster: ClusterSpec | None = None,
    batch: int | None = None,
    workers: int | None = 1,
) -> dict[str, Any]:
    """Run every (trial, policy); write and return the summary document.

    ``cluster``: run them on that Dask scheduler instead of in this process (the same
    summary, byte for byte; ``crn_hil.app.cluster``). ``batch``: runs stepped together in
    a process (default as many as fit the engine's memory bound; 1 = one by one).
    ``workers``: local processes, each given a contiguous part of the study's runs (None:
    one per CPU this process may use; the same summary, byte for byte)."""
    runs = study_runs(sim.policies, sim.trials, sim.seed, sim.params)
    if cluster is None:
        results, records = run_on_workers(
            sim.scenario, runs, sim.interference, progress, batch, workers
        )
    else:
        from crn_hil.app.cluster import simulate_runs

        results, records = simulate_runs(
            cluster, sim.scenario, runs, sim.interference, progress, batch
        )
    summary = build_summary(sim.scenario, sim.seed, results)
    if records:
        summary[META_KEY] = summary_record(records)
    if sim.study is not None:
        recipe = sim.study.to_dict() | {"trials": sim.trials, "seed": sim.seed}
        recipe["frames"] = sim.scenario.run.frames
        recipe["params"] = {p: resolve_params(p, sim.params.get(p)) for p in sim.policies}
        summary["study"] = recipe
    if sim.summary_json:
        write_summary(sim.summary_json, summary)
    return summary


def summary_lines(sim: Simulation, summary: dict[str, Any]) -> list[str]:
    """What ``crn-hil simulate`` prints: the run, the comparison table, where it went."""
    sc = sim.scenario
    out = [
        f"scenario {sc.name}: {sc.network.nodes} nodes, {sc.channels.count} channels, "
        f"{sc.run.frames} frames, {sim.trials} trial(s), seed {sim.seed}"
    ]
    if META_KEY in summary:
        md = summary[META_KEY]
        names = ", ".join(c["meta_file"] for c in md["captures"])
        offsets = ", ".join(f"{t['offset_db']:+.2f}" for t in md["trials"])
        out.append(f"interference captured: {names}; offset dB ({md['reference']}) {offsets}")
    if sim.study is not None:
        out.append(
            format_table(study_headers(SETTLE_FRAME), study_rows(summary["runs"], SETTLE_FRAME))
        )
    else:
        out.append(format_table(POLICY_HEADERS, policy_rows(summary["runs"])))
    if sim.summary_json:
        out.append(f"summary written to {sim.summary_json}")
    return out
