"""Run a report recipe: record (or reuse) every trial, replay every policy, simulate the rest.

Every trial's interference is recorded once (in-process, ``FrameLogger`` without the
Foxglove views) to the recipe's ``recordings`` directory, or an existing recording there
is reused; every policy (and the trade-off variants) is then replayed on it, all in one
lockstep batch (``recipe_jobs.trial_job``). With the recipe's ``interference`` (a SigMF
capture) each trial's tape is recorded from the capture, calibrated on that trial's
geometry. The long run (on
its own scenario, e.g. the loop profile) and the no-ordering study run in-process on
synthesised interference. The summaries go to
``OUT/summaries/``.

The jobs are top-level functions of plain data so that worker processes
(``crn_hil.app.pool``) can run them; results are gathered in job order, so the summaries
do not depend on which worker finished first. The same jobs go to a Dask cluster with
``--scheduler`` (``crn_hil.app.cluster.RecipeCluster``), one task per trial or group of
in-process runs.
"""

from __future__ import annotations

import contextlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from crn_hil.app.interference import open_interference
from crn_hil.app.pool import local_cpus, pool_map, progress_bar
from crn_hil.app.recipe_jobs import Runs, sim_job, trial_job
from crn_hil.policies import resolve_params
from crn_hil.run.engine import TrialResult
from crn_hil.run.summary import build_summary, write_summary
from crn_hil.scenario import Scenario
from crn_hil.seeding import trial_seed
from crn_hil.study.report_recipe import Recipe

if TYPE_CHECKING:
    from crn_hil.app.cluster_tasks import ClusterSpec


class _Here:
    """The recipe's jobs on this machine: ``workers`` local processes (or this one)."""

    def __init__(self, workers: int, quiet: bool):
        self.workers, self.quiet = workers, quiet

    def trials(self, jobs: list[dict[str, Any]], desc: str) -> list[tuple[list, bool]]:
        return self._map(trial_job, jobs, desc)

    def sims(self, jobs: list[dict[str, Any]], desc: str) -> list[list]:
        return self._map(sim_job, jobs, desc)

    def _map(self, fn, jobs: list[dict[str, Any]], desc: str) -> list:
        """``pool_map`` with a bar of jobs done."""
        if not jobs:
            return []
        with progress_bar(len(jobs), "job", desc, self.quiet) as bar:
            return pool_map(fn, jobs, self.workers, done=bar.update)


def _runner(cluster: ClusterSpec | None, workers: int, quiet: bool, rec_dir: Path, opened):
    """Where the jobs run: here, or on the Dask cluster ``cluster`` (a context manager)."""
    if cluster is None:
        return contextlib.nullcontext(_Here(workers, quiet))
    from crn_hil.app.cluster import recipe_cluster

    return recipe_cluster(cluster, rec_dir, opened, quiet)


# -- the recipe ----------------------------------------------------------------------------
@dataclass
class RecipeRun:
    """What ``run_recipe`` did: the summaries it wrote (path, document) and its timings."""

    docs: list[tuple[str, dict[str, Any]]]
    recordings: Path
    trials: int
    recorded: int  # recordings made now; the others were reused
    timings: dict[str, float] = field(default_factory=dict)  # part -> seconds of wall time


def _tradeoff_variants(recipe: Recipe, params: dict[str, dict[str, Any]]) -> Runs:
    """The trade-off's parameter sets other than the study's own, in the recipe's order."""
    variants: Runs = []
    to = recipe.tradeoff
    if to is None:
        return variants
    base = params.get(to.policy) or resolve_params(to.policy, None)
    for v in to.values:
        p = resolve_params(to.policy, base | {to.param: v})
        if p != base and (to.policy, p) not in variants:
            variants.append((to.policy, p))
    return variants


def _trial_jobs(recipe: Recipe, params: dict[str, dict[str, Any]], rec_dir: Path) -> list:
    st = recipe.study
    rec_params = params.get(recipe.record_policy) or resolve_params(recipe.record_policy, None)
    variants = _tradeoff_variants(recipe, params)
    inter = st.interference
    jobs = []
    for t in range(st.trials):
        runs = [(pid, params[pid]) for pid in st.policies]
        if recipe.tradeoff is not None and t < recipe.tradeoff.trials:
            runs += variants
        jobs.append(
            {
                "scenario": st.scenario.to_dict(),
                "trial": t,
                "seed": trial_seed(st.seed, t),
                "recording": str(rec_dir / f"trial-{t:03d}.mcap"),
                "record_policy": recipe.record_policy,
                "record_params": rec_params,
                "runs": runs,
                "interference": None if inter is None else inter.to_dict(),
            }
        )
    return jobs


def _sim_jobs(scenario: Scenario, seed: int, trials: int, runs: list[Runs]) -> list:
    """One job per (trial, group of runs), trial-major."""
    return [
        {"scenario": scenario.to_dict(), "trial": t, "seed": trial_seed(seed, t), "runs": group}
        for t in range(trials)
        for group in runs
    ]


class _Summaries:
    """Writes the recipe's summaries into one directory and keeps what it wrote."""

    def __init__(self, sdir: Path, recipe: Recipe):
        sdir.mkdir(parents=True, exist_ok=True)
        self.sdir = sdir
        self.seed = recipe.study.seed
        self.info = recipe.study.to_dict() | {"recipe": str(recipe.path)}
        self.docs: list[tuple[str, dict[str, Any]]] = []

    def emit(self, name: str, part: str, scenario: Scenario, results: list[TrialResult]) -> None:
        doc = build_summary(scenario, self.seed, results)
        doc["study"] = self.info | {"part": part}
        path = self.sdir / name
        write_summary(path, doc)
        self.docs.append((str(path), json.loads(path.read_text())))


def run_recipe(
    recipe: Recipe,
    out: Path,
    quiet: bool,
    workers: int | None,
    cluster: ClusterSpec | None = None,
    batch: int | None = None,
) -> RecipeRun:
    """Record/replay/simulate what the recipe asks; write the summaries; return them.
    ``cluster``: run the jobs on that Dask scheduler (the same summaries, byte for byte).
    ``batch``: the runs of a job (a trial's runs, a group of in-process runs) stepped
    together, at most (default as many as fit the engine's memory bound; 1 = one by one)."""
    with contextlib.ExitStack() as stack:  # holds the cluster's connection, if any
        return _run_recipe(recipe, out, quiet, workers, cluster, stack, batch)


def _run_recipe(recipe: Recipe, out: Path, quiet: bool, workers: int | None,
                cluster: ClusterSpec | None, stack: contextlib.ExitStack,
                batch: int | None) -> RecipeRun:  # fmt: skip
    st = recipe.study
    workers = workers if workers is not None else recipe.workers
    workers = workers or local_cpus()
    params = {p: resolve_params(p, st.params.get(p)) for p in st.policies}
    rec_dir = recipe.recordings or (out / "recordings")
    opened = open_interference(st.interference, st.scenario)  # checked once, before anything
    runner = stack.enter_context(_runner(cluster, workers, quiet, rec_dir, opened))
    rec_dir.mkdir(parents=True, exist_ok=True)
    jobs = [j | {"batch": batch} for j in _trial_jobs(recipe, params, rec_dir)]
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    done = runner.trials(jobs, "record+replay")
    timings["record_replay_s"] = time.perf_counter() - t0
    main = [r for rs, _ in done for r in rs if params.get(r.policy) == r.params]
    extra = [r for rs, _ in done for r in rs if params.get(r.policy) != r.params]
    summaries = _Summaries(out / "summaries", recipe)
    summaries.emit("study-summary.json", "study", st.scenario, main)
    if extra:
        summaries.emit("tradeoff-summary.json", "tradeoff", st.scenario, extra)
    if recipe.long_run is not None:
        lr = recipe.long_run
        lrs = lr.scenario
        runs = [[(pid, resolve_params(pid, st.params.get(pid)))] for pid in lr.policies]
        t0 = time.perf_counter()
        jobs = [j | {"batch": batch} for j in _sim_jobs(lrs, st.seed, lr.trials, runs)]
        res = runner.sims(jobs, "long run")
        timings["long_run_s"] = time.perf_counter() - t0
        summaries.emit("long-run-summary.json", "long_run", lrs, [r for rs in res for r in rs])
    if recipe.no_ordering is not None:
        no = recipe.no_ordering
        runs = [[(pid, resolve_params(pid, st.params.get(pid))) for pid in no.policies]]
        t0 = time.perf_counter()
        jobs = [j | {"batch": batch} for j in _sim_jobs(no.scenario, st.seed, no.trials, runs)]
        res = runner.sims(jobs, "no ordering")
        timings["no_ordering_s"] = time.perf_counter() - t0
        summaries.emit("no-ordering-summary.json", "no_ordering", no.scenario,
                       [r for rs in res for r in rs])  # fmt: skip
    recorded = sum(1 for _, rec in done if rec)
    return RecipeRun(summaries.docs, rec_dir, st.trials, recorded, timings)
