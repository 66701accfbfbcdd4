"""The jobs of a report recipe: record (or reuse) one trial and replay its runs on it, or
run a group of in-process runs. Top-level functions of plain data, so that spawned worker
processes and Dask workers (``crn_hil.app.cluster_tasks``) run them alike."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from crn_hil.app.interference import META_KEY, open_interference, trial_source
from crn_hil.app.replay import replay_runs
from crn_hil.io.log.frame_writer import FrameLogger
from crn_hil.io.log.reader import open_run_log
from crn_hil.io.log.run_info import make_run_info
from crn_hil.io.log.writer import RunLogWriter
from crn_hil.policies import resolve_params
from crn_hil.rf.capture_spec import CaptureSpec
from crn_hil.rf.geometry import make_geometry
from crn_hil.run.engine import RunInputs, TrialResult, run_batch
from crn_hil.scenario import Scenario, scenario_from_dict
from crn_hil.study.report_recipe import RecipeError

Runs = list[tuple[str, dict[str, Any]]]  # (policy id, resolved parameters)


def _recording_ok(path: Path, scenario: Scenario, seed: int, spec: CaptureSpec | None) -> None:
    info = open_run_log(path).info
    if info.seed != seed or scenario_from_dict(info.scenario) != scenario:
        raise RecipeError(
            f"{path} exists but was recorded with another scenario or seed (seed "
            f"{info.seed}, scenario {info.scenario.get('name')!r}; wanted seed {seed}, "
            f"scenario {scenario.name!r}); delete it or set another `recordings` directory"
        )
    md = info.extra.get(META_KEY)
    md = md if isinstance(md, dict) else {}
    want = None if spec is None else [str(Path(p).resolve()) for p in spec.paths]
    got = md.get("sources")
    keys = ("loop", "start_s", "full_scale_dbw")
    if got != want or (spec is not None and any(md.get(k) != getattr(spec, k) for k in keys)):
        raise RecipeError(
            f"{path} exists but its interference is not the recipe's (recorded: "
            f"{got or 'synthesised'}; wanted: {want or 'synthesised'}); delete it or set "
            "another `recordings` directory"
        )


def _record(path: Path, scenario: Scenario, seed: int, trial: int, policy: str,
            params: dict[str, Any], spec: CaptureSpec | None = None,
            others: Runs = (), batch: int | None = None,
            progress=None) -> list[TrialResult]:  # fmt: skip
    """Record one trial in-process (``RunLogWriter`` writes ``path.part`` and renames it
    when complete, so an interrupted study never leaves a partial recording to reuse).
    ``spec``: a capture as the tape (its SHA-512 already checked by the recipe's run).

    ``others`` (policy, parameters) run beside the recording on the same interference, in
    one batch, and give what their replays on the recording give (the recording holds
    that interference bit for bit); returns the recorded run's result, then theirs."""
    info = make_run_info(scenario, seed, policy, params, trial=trial)
    source = None
    opened = open_interference(spec, scenario, hashes_checked=True)
    if opened is not None:
        source, info.extra[META_KEY] = trial_source(opened, scenario, seed)
    geometry = make_geometry(scenario, seed)
    with RunLogWriter(path, force=True, keep_partial=False) as w:
        w.start(info)
        logger = FrameLogger(w, scenario, geometry, views_on=False)
        runs = [RunInputs(scenario, policy, seed, trial, params, source, geometry, logger)]
        for pid, p in others:
            # as a replay resolves them: the recorded policy from its recorded parameters
            p = resolve_params(pid, (params if pid == policy else {}) | dict(p or {}))
            runs.append(RunInputs(scenario, pid, seed, trial, p, source, geometry))
        return run_batch(runs, progress, batch)


def _spec(job: dict[str, Any]) -> CaptureSpec | None:
    d = job.get("interference")
    if d is None:
        return None
    return CaptureSpec.from_dict(d)


def trial_job(job: dict[str, Any], progress=None) -> tuple[list[TrialResult], bool]:
    """Record (or reuse) trial ``t``'s recording and run every wanted (policy, params) on
    its interference: beside the recording in one batch, or replayed on it together.
    ``progress`` gets 1 per frame of each run."""
    scenario = scenario_from_dict(job["scenario"])
    t, seed, path = job["trial"], job["seed"], Path(job["recording"])
    rec_policy, rec_params = job["record_policy"], job["record_params"]
    batch = job.get("batch")
    done: dict[tuple[str, str], TrialResult] = {}
    recorded = False
    spec = _spec(job)
    rec_key = (rec_policy, json.dumps(rec_params, sort_keys=True))
    wanted = {(p, json.dumps(params, sort_keys=True)): (p, params) for p, params in job["runs"]}
    if path.exists():
        _recording_ok(path, scenario, seed, spec)
        # every policy and variant of the trial on one reading of the recording
        ran = replay_runs(path, list(wanted.values()), batch, progress)
        done.update(zip(wanted, ran, strict=True))
    else:
        others = {key: run for key, run in wanted.items() if key != rec_key}
        ran = _record(path, scenario, seed, t, rec_policy, rec_params, spec,
                      list(others.values()), batch, progress)  # fmt: skip
        done.update(zip([rec_key, *others], ran, strict=True))
        recorded = True
    out = []
    for pid, params in job["runs"]:
        r = done[(pid, json.dumps(params, sort_keys=True))]
        r.trial = t
        out.append(r)
    return out, recorded


def sim_job(job: dict[str, Any], progress=None) -> list[TrialResult]:
    """Every (policy, params) of ``job`` in-process on synthesised interference;
    ``progress`` gets 1 per frame of each run."""
    scenario = scenario_from_dict(job["scenario"])
    seed, trial = job["seed"], job["trial"]
    runs = [RunInputs(scenario, pid, seed, trial, params) for pid, params in job["runs"]]
    return run_batch(runs, progress, job.get("batch"))
