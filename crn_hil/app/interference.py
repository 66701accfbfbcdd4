"""Captured interference in the commands: ``--interference CAPTURE`` and a study's
``interference = ...``.

The captures are opened here, in the application layer (the run code never reads files):
``open_interference`` opens and checks them before anything runs or is written (schema,
sizes, SHA-512, the channels covered, the length against the run), then ``trial_source``
builds each trial's ``CapturedInterference`` (its calibration offset depends on the
trial's geometry) and the record of it that goes into the recording's run info.
``interference_lines`` is how ``crn-hil info`` shows that record.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from crn_hil.text import printable

if TYPE_CHECKING:  # the SigMF reader (sigmf, jsonschema) is imported only when a capture is used
    from crn_hil.io.sigmf_files.interference import OpenedCaptures
    from crn_hil.rf.capture import CapturedInterference
    from crn_hil.rf.capture_spec import CaptureSpec
    from crn_hil.run.engine import TrialResult
    from crn_hil.run.simulation import RunSpec
    from crn_hil.scenario import Scenario

META_KEY = "interference"  # RunInfo.extra[META_KEY], and the summary's key


def open_interference(
    spec: CaptureSpec | None, scenario: Scenario, *, hashes_checked: bool = False
) -> OpenedCaptures | None:
    """The captures of ``spec`` opened and checked against ``scenario`` (None: none);
    ``hashes_checked``: their SHA-512 was checked earlier in this run."""
    if spec is None:
        return None
    from crn_hil.io.sigmf_files.interference import open_spec

    opened = open_spec(spec, hashes_checked=hashes_checked)
    opened.check(scenario)
    return opened


def trial_source(
    opened: OpenedCaptures, scenario: Scenario, seed: int
) -> tuple[CapturedInterference, dict[str, Any]]:
    """Trial ``seed``'s source (calibrated on its geometry) and its run-info record."""
    from crn_hil.rf.geometry import make_geometry

    source = opened.source(scenario, make_geometry(scenario, seed))
    return source, opened.run_metadata(source)


def run_on_captures(
    scenario: Scenario,
    runs: Sequence[RunSpec],
    opened: OpenedCaptures | None,
    progress: Callable[[int], None] | None = None,
    batch: int | None = None,
) -> tuple[list[TrialResult], list[tuple[int, int, dict[str, Any]]]]:
    """``runs`` in the batched engine, each trial's interference from the captures
    ``opened`` (None: synthesised): the results in order, and (trial, seed, run-info
    record) of each trial's capture, in trial order (none on synthesised interference)."""
    from crn_hil.run.simulation import run_batch

    records: dict[int, tuple[int, dict[str, Any]]] = {}
    source_for = None
    if opened is not None:

        def source_for(trial: int, seed: int) -> CapturedInterference:
            # one source per trial: the engine makes each of its frames once for all the
            # trial's runs
            source, md = trial_source(opened, scenario, seed)
            records[trial] = (seed, md)
            return source

    results = run_batch(scenario, runs, progress, source_for, batch)
    return results, [(t, seed, md) for t, (seed, md) in sorted(records.items())]


def run_on_workers(
    scenario: Scenario,
    runs: Sequence[RunSpec],
    opened: OpenedCaptures | None,
    progress: Callable[[int], None] | None = None,
    batch: int | None = None,
    workers: int | None = 1,
) -> tuple[list[TrialResult], list[tuple[int, int, dict[str, Any]]]]:
    """``run_on_captures`` on ``workers`` local processes (None: one per CPU this process
    may use; at most one per run): ``runs`` cut into that many contiguous groups
    (``pool.split``), each run by ``run_on_captures`` in its worker (the captures opened
    there again), the results put back in the runs' order: the same as one process."""
    from crn_hil.app.pool import pool_map, split, worker_count

    n = worker_count(workers, len(runs))
    if n == 1:
        return run_on_captures(scenario, runs, opened, progress, batch)
    spec = None if opened is None else opened.spec.to_dict()
    jobs = [
        {"scenario": scenario, "runs": group, "interference": spec, "batch": batch}
        for group in split(runs, n)
    ]
    done = pool_map(_captures_job, jobs, n, progress)
    records: dict[int, tuple[int, dict[str, Any]]] = {}
    for _, recs in done:  # a trial cut over two groups gives the same record twice
        records.update((t, (seed, md)) for t, seed, md in recs)
    results = [r for rs, _ in done for r in rs]
    return results, [(t, seed, md) for t, (seed, md) in sorted(records.items())]


def _captures_job(job: dict[str, Any], progress: Callable[[int], None] | None):
    """One worker's group of ``run_on_workers`` (the hashes were checked by the parent)."""
    from crn_hil.rf.capture_spec import CaptureSpec

    spec = job["interference"]
    spec = None if spec is None else CaptureSpec.from_dict(spec)
    opened = open_interference(spec, job["scenario"], hashes_checked=True)
    return run_on_captures(job["scenario"], job["runs"], opened, progress, job["batch"])


def planned_capture(
    spec: CaptureSpec | None, scenario: Scenario, seed: int
) -> tuple[CapturedInterference, dict[str, Any]] | None:
    """``spec``'s captures opened and checked, and trial ``seed``'s source with its run-info
    record (None without a capture)."""
    opened = open_interference(spec, scenario)
    return None if opened is None else trial_source(opened, scenario, seed)


def summary_record(records: list[tuple[int, int, dict[str, Any]]]) -> dict[str, Any]:
    """The summary's ``interference`` entry from (trial, seed, run-info record) per trial:
    the captures and the plan once, the offset per trial; no absolute paths."""
    from crn_hil.io.sigmf_files.interference import portable

    first = portable(records[0][2])
    first.pop("offset_db")
    first["trials"] = [
        {"trial": t, "seed": seed, "offset_db": md["offset_db"]} for t, seed, md in records
    ]
    return first


def interference_lines(md: dict[str, Any]) -> list[str]:
    """What ``crn-hil info`` prints about a recording's captured interference (every text
    read from the file escaped by ``printable``; a malformed record prints what it can)."""
    pad = " " * 12
    ref = printable(md.get("reference", "?"))
    offset = md.get("offset_db")
    how = f"offset {offset:+.2f} dB ({ref})" if isinstance(offset, int | float) else f"({ref})"
    caps = [c for c in md.get("captures", []) if isinstance(c, dict)]
    lines = [
        f"interference captured: {len(caps)} capture(s); {how}; loop "
        f"{'on' if md.get('loop') else 'off'}; start {printable(md.get('start_s', 0))} s; "
        f"{printable(md.get('capture_frames', '?'))} frames held"
    ]
    plan = md.get("channel_plan")
    plan = plan if isinstance(plan, list) else []
    for i, cap in enumerate(caps):
        chans = [str(n) for n, c in enumerate(plan) if c == i]
        lines.append(pad + _capture_line(i, cap, chans))
        for key in ("datetime", "hw", "description", "author", "recorder", "license"):
            if key in cap:
                lines.append(f"{pad}  {key}: {printable(cap[key])}")
        if "sha512" in cap:
            checked = "checked" if cap.get("sha512_checked") else "not checked"
            lines.append(f"{pad}  sha512: {printable(cap['sha512'])} ({checked})")
    return lines


def _capture_line(i: int, cap: dict[str, Any], channels: list[str]) -> str:
    def num(key: str, scale: float, fmt: str) -> str:
        x = cap.get(key)
        return format(x / scale, fmt) if isinstance(x, int | float) else "?"

    used = f"channels {', '.join(channels)}" if channels else "no channel"
    return (
        f"[{i}] {printable(cap.get('meta_file', '?'))}: {printable(cap.get('datatype', '?'))}, "
        f"{num('sample_rate_hz', 1e6, '.3f')} MS/s at {num('frequency_hz', 1e9, '.6f')} GHz, "
        f"{printable(cap.get('num_channels', '?'))} antenna(s), {num('duration_s', 1, '.3f')} s "
        f"-> {used}"
    )
