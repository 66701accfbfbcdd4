"""Replay: run channel-selection policies on a recording's interference tape.

``replay_recording(path, policies, ...)`` reads the scenario, seed, policy parameters and
geometry from the recording, streams its ``/env/tape`` into the emulator
(``crn_hil.io.log.tape.RecordedTape``) and runs each policy through the same engine,
nodes and coordinator as the live run. Echo, thermal noise, collisions and the policies'
draws are rebuilt from the seed (the recorded one unless ``seed`` is given); the
interference is always the tape. Replaying the recorded policy with the recorded seed
reproduces the recording message for message (``tests/test_replay.py``).

With ``out`` every replayed run is written in the recording format (``FrameLogger``); the
run metadata is derived from the recording (its start time included), so the same replay
gives the same bytes.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from crn_hil.errors import PolicyError, RecordingError, TransportError
from crn_hil.files import check_outputs

if TYPE_CHECKING:  # the modules a replay needs are imported where it needs them
    from crn_hil.io.log.codec import RunInfo
    from crn_hil.io.log.reader import RunLog
    from crn_hil.io.log.tape import TapeExtent
    from crn_hil.run.engine import TrialResult
    from crn_hil.scenario import Scenario

BUSES = ("inproc", "zenoh")


@dataclass(frozen=True)
class ReplayPlan:
    """What a replay will do, checked before anything runs or is written."""

    log: RunLog
    scenario: Scenario  # the recorded scenario, cut to ``frames``
    seed: int
    frames: int
    extent: TapeExtent
    policies: list[str]
    params: dict[str, dict[str, Any]]  # resolved, per policy
    outputs: dict[str, Path]  # per policy, if writing
    views: bool  # write the Foxglove /viz/* topics into the outputs
    bus: str = "inproc"  # "zenoh": one process group per policy (``run_plan``)

    @property
    def truncated(self) -> bool:
        return not self.extent.complete

    def notes(self) -> list[str]:
        """One-line remarks the CLI prints (e.g. a truncated input)."""
        out = []
        e = self.extent
        if not e.complete:
            out.append(
                f"note: {self.log.path} is truncated; its {e.frames} intact tape frames (of "
                f"{e.planned} planned) are replayable, replaying {self.frames}"
            )
        return out


def expand_policies(policies: str | Sequence[str]) -> list[str]:
    from crn_hil.policies import get_spec, policy_ids

    ids = [policies] if isinstance(policies, str) else list(policies)
    if not ids:
        raise PolicyError("no policy given; pass a policy id or 'all'")
    out: list[str] = []
    for pid in ids:
        for p in policy_ids() if pid == "all" else [pid]:
            get_spec(p)  # PolicyError naming the known ids
            if p not in out:
                out.append(p)
    return out


def output_paths(out: str | Path | None, policies: Sequence[str]) -> dict[str, Path]:
    """One file per policy: ``out`` itself for one policy, ``<stem>-<policy><suffix>`` for
    several."""
    if out is None:
        return {}
    out = Path(out)
    if len(policies) == 1:
        return {policies[0]: out}
    return {p: out.with_name(f"{out.stem}-{p}{out.suffix or '.mcap'}") for p in policies}


def plan_replay(
    path: str | Path,
    policies: str | Sequence[str],
    *,
    seed: int | None = None,
    frames: int | None = None,
    params: dict[str, dict[str, Any]] | None = None,
    out: str | Path | None = None,
    force: bool = False,
    bus: str = "inproc",
    views: bool | None = None,
    summary_json: str | Path | None = None,
) -> ReplayPlan:
    """Check every input (file, tape, policies, params, frames, outputs); run nothing.

    The outputs (``out`` per policy, ``summary_json``) may not be the recording, each
    other, or existing files unless ``force``."""
    from crn_hil.io.log.reader import open_run_log
    from crn_hil.io.log.tape import recorded_views, tape_extent
    from crn_hil.policies import resolve_params

    if bus not in BUSES:
        raise TransportError(f"--bus {bus!r}: use one of {', '.join(BUSES)}")
    log = open_run_log(path)
    info = log.info
    ids = expand_policies(policies)
    params = dict(params or {})
    for pid in params:
        if pid not in ids:
            raise PolicyError(f"--param {pid}.*: policy {pid} is not being replayed")
    resolved = {}
    for pid in ids:
        base = dict(info.params) if pid == info.policy else {}
        resolved[pid] = resolve_params(pid, base | dict(params.get(pid, {})))
    extent = tape_extent(log)
    if extent.frames == 0:
        raise RecordingError(
            f"{log.path} holds no interference tape ({'/env/tape'} is empty or missing); "
            "replay needs a recording made with crn-hil record"
        )
    if frames is None:
        frames = extent.frames
    elif frames > extent.frames:
        what = "holds" if extent.complete else "is truncated and holds"
        raise RecordingError(
            f"--frames {frames}: {log.path} {what} only {extent.frames} tape frames; "
            f"use --frames {extent.frames} or less"
        )
    elif frames < 1:
        raise RecordingError(f"--frames {frames}: give at least 1 frame")
    outputs = output_paths(out, ids)
    named: dict[str, Path | str | None] = {
        "--out" if len(outputs) == 1 else f"--out ({pid})": p for pid, p in outputs.items()
    }
    named["--summary-json"] = summary_json
    check_outputs(named, [log.path], force=force)
    return ReplayPlan(
        log=log,
        scenario=log.scenario.with_frames(frames),
        seed=info.seed if seed is None else int(seed),
        frames=frames,
        extent=extent,
        policies=ids,
        params=resolved,
        outputs=outputs,
        views=(recorded_views(log) if outputs else False) if views is None else views,
        bus=bus,
    )


def run_plan(
    plan: ReplayPlan,
    progress: Callable[[int], None] | None = None,
    batch: int | None = None,
    workers: int | None = 1,
) -> list[TrialResult]:
    """Replay every policy of ``plan``: in-process, all policies stepping together on one
    reading of the tape (``crn_hil.run.engine.run_batch``; ``batch`` policies at a time,
    default all within its memory bound, 1 = one after the other), or with ``plan.bus ==
    "zenoh"`` as distributed processes, one process group per policy.

    ``workers``: local processes (None: one per CPU this process may use; at most one per
    policy); the policies are cut into that many contiguous groups (``pool.split``), each
    replayed as above in its worker (writing its own ``out`` files) and the results put
    back in the policies' order: the same results and bytes as one process."""
    if plan.bus == "zenoh":
        return _run_plan_zenoh(plan, progress)
    from crn_hil.app.pool import pool_map, split, worker_count

    runs = [(pid, plan.params[pid], plan.outputs.get(pid)) for pid in plan.policies]
    n = worker_count(workers, len(runs))
    jobs = [{"plan": plan, "runs": group, "batch": batch} for group in split(runs, n)]
    return [r for rs in pool_map(_replay_job, jobs, n, progress) for r in rs]


def _replay_job(job: dict[str, Any], progress: Callable[[int], None] | None) -> list[TrialResult]:
    """One worker's group of ``run_plan``: its files are published once every group has
    run (``pool.commit_gate``), so a failed replay writes none."""
    from crn_hil.app.pool import commit_gate

    return _replay_batch(job["plan"], job["runs"], progress, job["batch"], commit_gate)


def replay_runs(
    path: str | Path,
    runs: Sequence[tuple[str, dict[str, Any] | None]],
    batch: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[TrialResult]:
    """Replay every (policy id, parameters) of ``runs`` on the recording at ``path``, the
    same policy several times with different parameters if asked (a study's variants),
    all stepping together on one reading of the tape; the results in order. Parameters
    are resolved as ``plan_replay`` resolves them (the recorded policy from its recorded
    parameters)."""
    from crn_hil.policies import resolve_params

    plan = plan_replay(path, sorted({pid for pid, _ in runs}))
    info = plan.log.info
    jobs = []
    for pid, params in runs:
        base = dict(info.params) if pid == info.policy else {}
        jobs.append((pid, resolve_params(pid, base | dict(params or {})), None))
    return _replay_batch(plan, jobs, progress, batch)


def _replay_batch(
    plan: ReplayPlan,
    runs,
    progress,
    batch: int | None,
    before_publish: Callable[[], None] | None = None,
) -> list[TrialResult]:
    """``runs``: (policy id, resolved parameters, output path or None) each; one
    ``RecordedTape`` serves them all. ``before_publish`` runs after the last frame, before
    the files take their names (it may raise: then they are deleted)."""
    from crn_hil.io.log.frame_writer import FrameLogger
    from crn_hil.io.log.tape import RecordedTape, recorded_geometry
    from crn_hil.io.log.writer import RunLogWriter
    from crn_hil.run.engine import RunInputs, run_batch

    info = plan.log.info
    geometry = recorded_geometry(plan.log)
    tape = RecordedTape(plan.log, plan.scenario, plan.frames)
    try:
        with ExitStack() as files:
            inputs = []
            for pid, params, dst in runs:
                logger = None
                if dst is not None:
                    # existence was checked by plan_replay; a failed replay leaves no file
                    w = files.enter_context(RunLogWriter(dst, force=True, keep_partial=False))
                    w.start(_replay_info(plan, pid))
                    logger = FrameLogger(w, plan.scenario, geometry, views_on=plan.views)
                inputs.append(RunInputs(plan.scenario, pid, plan.seed, info.trial, params, tape,
                                        geometry, logger))  # fmt: skip
            results = run_batch(inputs, progress, batch)
            if before_publish is not None:
                before_publish()
            return results
    finally:
        tape.close()


def _replay_info(plan: ReplayPlan, pid: str) -> RunInfo:
    """The run metadata of ``pid``'s replay (the same for both buses)."""
    from crn_hil.io.log.run_info import make_run_info

    info = plan.log.info
    run_info = make_run_info(
        plan.scenario,
        plan.seed,
        pid,
        plan.params[pid],
        trial=info.trial,
        run_id=f"replay-{pid}-s{plan.seed}-of-{info.run_id}",
        mode="replay",
    )
    run_info.extra.update(replay_source(plan))
    return run_info


def _run_plan_zenoh(plan: ReplayPlan, progress: Callable[[int], None] | None) -> list[TrialResult]:
    """Each policy as ``crn-hil record`` runs it (recorder, emulator, nodes, coordinator
    over Zenoh on loopback), one process group after the other. Every process takes the
    recorded geometry and the emulator streams the tape from the recording itself (the
    path is passed, not the data). The recorder writes the replay log (a temporary file
    without ``--out``); the result is rebuilt from its ``/truth/metrics``."""
    from crn_hil.io.bus.processes import record_distributed
    from crn_hil.io.log.reader import trial_result_from_log

    results = []
    with tempfile.TemporaryDirectory(prefix="crn-hil-replay-") as tmp:
        for pid in plan.policies:
            dst = plan.outputs.get(pid) or Path(tmp) / f"{pid}.mcap"
            res = record_distributed(
                _replay_info(plan, pid),
                dst,
                force=True,  # existence was checked by plan_replay
                views_on=plan.views,
                progress=progress,
                replay=plan.log.path,
            )
            if res.node_exits:
                lost = ", ".join(f"node {m} (exit {c})" for m, c in sorted(res.node_exits.items()))
                raise TransportError(
                    f"replay of {pid} over Zenoh: {lost} died during the run, so the replay "
                    f"is not the in-process one; {dst} holds what ran. Replay again"
                )
            results.append(trial_result_from_log(dst))
    return results


def replay_source(plan: ReplayPlan) -> dict[str, Any]:
    """Where a replay's interference came from (goes into its metadata and summary): the
    recording, and the capture its tape was made from if it was (``interference``)."""
    info = plan.log.info
    source = {
        "run_id": info.run_id,
        "policy": info.policy,
        "seed": info.seed,
        "trial": info.trial,
        "tape_frames": plan.extent.frames,
        "complete": plan.extent.complete,
    }
    if "interference" in info.extra:
        source["interference"] = info.extra["interference"]
    return {"replay_of": source, "replay_frames": plan.frames}


def replay_recording(
    path: str | Path,
    policies: str | Sequence[str],
    *,
    seed: int | None = None,
    frames: int | None = None,
    params: dict[str, dict[str, Any]] | None = None,
    out: str | Path | None = None,
    progress: Callable[[int], None] | None = None,
    force: bool = False,
    bus: str = "inproc",
    views: bool | None = None,
    batch: int | None = None,
    workers: int | None = 1,
) -> list[TrialResult]:
    """Replay ``policies`` (ids, or "all") on the recording at ``path``.

    ``seed``: default the recorded seed (changes noise, echo phase, collisions and policy
    draws; the interference stays the tape). ``frames``: a prefix of the recording.
    ``params``: ``{policy: {key: value}}``; the recorded policy starts from its recorded
    parameters. ``out``: write each replay as a recording (one policy: that path; several:
    ``<stem>-<policy>.mcap``); an existing file is refused unless ``force``; ``views``: write
    the Foxglove /viz/* topics (default: if the recording has them). ``progress`` is
    called with 1 per frame replayed. ``batch``: policies stepped together on one reading
    of the tape (default all, within a memory bound; 1 = one after the other), in each of
    ``workers`` local processes (``run_plan``; None = one per CPU). Returns one
    TrialResult per policy, in order. Raises RecordingError / PolicyError / TransportError
    (nothing written) on bad input."""
    plan = plan_replay(
        path,
        policies,
        seed=seed,
        frames=frames,
        params=params,
        out=out,
        force=force,
        bus=bus,
        views=views,
    )
    return run_plan(plan, progress, batch, workers)


__all__ = [
    "BUSES",
    "ReplayPlan",
    "expand_policies",
    "output_paths",
    "plan_replay",
    "replay_recording",
    "replay_runs",
    "replay_source",
    "run_plan",
]
