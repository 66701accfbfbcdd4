"""Record one trial to one MCAP file, in this process or as the distributed network.

``record_inproc`` runs the engine with a recording observer (``FrameLogger``) in this
process; ``record_over_bus`` starts every actor as its own OS process over Zenoh on
loopback (``crn_hil.io.bus.processes.record_distributed``). Both write the same messages
(same bytes) through ``RunLogWriter``. Each returns what it did as a small result whose
``lines()`` are what ``crn-hil record`` prints.

``interference``: a capture as the tape (``crn_hil.app.interference``). It is opened and
checked before the output is created, calibrated on the trial's geometry, and recorded in
the run info (``extra["interference"]``); a distributed run's emulator reopens it from
there and builds the same tape.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterable
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from crn_hil.app.interference import META_KEY, planned_capture, summary_record
from crn_hil.errors import RecordingError
from crn_hil.files import check_outputs
from crn_hil.io.log.frame_writer import FrameLogger
from crn_hil.io.log.run_info import make_run_info
from crn_hil.io.log.writer import DEFAULT_CHUNK_SIZE, RunLogWriter
from crn_hil.rf.geometry import make_geometry
from crn_hil.run.engine import run_trial
from crn_hil.run.summary import build_summary, write_summary
from crn_hil.scenario import Scenario

if TYPE_CHECKING:
    from crn_hil.io.log.run_info import RunInfo
    from crn_hil.rf.capture import CapturedInterference
    from crn_hil.rf.capture_spec import CaptureSpec

#: opens a progress display for a number of frames; yields the per-frame update (or None)
Progress = Callable[[int], AbstractContextManager[Callable[[int], None] | None]]


def no_progress(total: int) -> AbstractContextManager[None]:
    return contextlib.nullcontext()


@dataclass(frozen=True)
class LogOptions:
    """How the MCAP file is written."""

    force: bool = False  # overwrite an existing file
    chunk_size: int = DEFAULT_CHUNK_SIZE  # uncompressed bytes; a killed run loses one chunk
    compression: str = "zstd"
    views_on: bool = True  # the derived Foxglove /viz/* topics


@dataclass(frozen=True)
class BusOptions:
    """How the distributed run is started and paced."""

    realtime: bool = False  # pace frames at the scenario's frame time
    listen: str | None = None  # the hub's endpoint (default tcp/127.0.0.1:<free port>)
    frame_timeout_s: float = 10.0  # wait for a silent node before going on without it
    start: str = "forkserver"  # or "subprocess": each a fresh `python -m crn_hil.cli ...`
    serve_port: int | None = None  # serve the recorded topics live to Foxglove


def _planned_info(
    scenario: Scenario, seed: int, policy: str, params: dict[str, Any],
    interference: CaptureSpec | None, mode: str,
) -> tuple[RunInfo, CapturedInterference | None]:  # fmt: skip
    """The run info and, with a capture, the trial's source (its record in the info)."""
    info = make_run_info(scenario, seed, policy, params, mode=mode)
    planned = planned_capture(interference, scenario, seed)
    if planned is None:
        return info, None
    source, info.extra[META_KEY] = planned
    return info, source


def _summary(scenario: Scenario, seed: int, result, info: RunInfo) -> dict[str, Any]:
    summary = build_summary(scenario, seed, [result])
    if META_KEY in info.extra:
        summary[META_KEY] = summary_record([(0, seed, info.extra[META_KEY])])
    return summary


def check_out_path(
    out: Path,
    force: bool,
    summary_json: str | Path | None = None,
    inputs: Iterable[str | Path | None] = (),
) -> None:
    """Fail before any work if an output may not be written: ``out`` or ``summary_json``
    existing without ``force``, the two the same file, either one an input."""
    check_outputs(
        {"--out": out, "--summary-json": summary_json}, inputs, force=force, parts=["--out"]
    )


@dataclass(frozen=True)
class InprocRecord:
    """What ``record_inproc`` did."""

    out: Path
    scenario: Scenario
    policy: str
    seed: int
    frames: int
    messages: int
    wall_s: float

    def lines(self) -> list[str]:
        size_mb = self.out.stat().st_size / 1e6
        sc, wall = self.scenario, self.wall_s
        return [
            f"recorded {self.frames} frames ({sc.network.nodes} nodes, "
            f"{sc.channels.count} channels), policy {self.policy}, seed {self.seed}: "
            f"{self.messages} messages, {size_mb:.1f} MB in {wall:.1f} s "
            f"({self.frames / wall:.1f} frames/s, {size_mb / wall:.1f} MB/s) -> {self.out}"
        ]


def record_inproc(
    scenario: Scenario,
    policy: str,
    seed: int,
    params: dict[str, Any],
    out: Path,
    log: LogOptions = LogOptions(),
    summary_json: str | Path | None = None,
    progress: Progress = no_progress,
    interference: CaptureSpec | None = None,
) -> InprocRecord:
    """Run one trial in this process, record it to ``out`` (and the summary, if asked)."""
    t0 = time.perf_counter()
    info, source = _planned_info(scenario, seed, policy, params, interference, "in-process")
    with RunLogWriter(
        out, chunk_size=log.chunk_size, compression=log.compression, force=log.force
    ) as w:
        w.start(info)
        logger = FrameLogger(w, scenario, make_geometry(scenario, seed), views_on=log.views_on)
        with progress(scenario.run.frames) as update:
            result = run_trial(
                scenario, policy, seed, params=params, source=source, observer=logger,
                progress=update,
            )  # fmt: skip
    wall = time.perf_counter() - t0
    if summary_json:
        write_summary(summary_json, _summary(scenario, seed, result, info))
    return InprocRecord(out, scenario, policy, seed, logger.frames, w.messages, wall)


@dataclass(frozen=True)
class BusRecord:
    """What ``record_over_bus`` did, with the recording's ``crn-hil.bus`` report."""

    out: Path
    scenario: Scenario
    policy: str
    seed: int
    processes: int
    endpoint: str
    frames: int  # frames the coordinator completed
    run_wall_s: float  # the coordinator's start to the last frame done
    wall_s: float
    realtime: bool
    report: dict[str, Any] = field(default_factory=dict)

    def lines(self) -> list[str]:
        size_mb = self.out.stat().st_size / 1e6
        rep, sc = self.report, self.scenario
        out = [
            f"recorded {rep.get('frames_recorded', '?')} frames ({sc.network.nodes} nodes, "
            f"{sc.channels.count} channels) over Zenoh ({self.processes} processes, hub "
            f"{self.endpoint}), policy {self.policy}, seed {self.seed}: {size_mb:.1f} MB in "
            f"{self.wall_s:.1f} s (frames 0..{self.frames - 1} in {self.run_wall_s:.2f} s = "
            f"{self.frames / max(self.run_wall_s, 1e-9):.1f} frames/s) -> {self.out}"
        ]
        if self.realtime:
            out.append(f"real-time pacing: {rep.get('late_frames')} frames missed their deadline")
        for m, frames in sorted(rep.get("missing", {}).items()):
            out.append(
                f"node {m} missing in {len(frames)} frames (first {frames[0]}, last {frames[-1]})"
            )
        return out


def record_over_bus(
    scenario: Scenario,
    policy: str,
    seed: int,
    params: dict[str, Any],
    out: Path,
    log: LogOptions = LogOptions(),
    bus: BusOptions = BusOptions(),
    summary_json: str | Path | None = None,
    progress: Progress = no_progress,
    notify: Callable[[str], None] | None = None,
    interference: CaptureSpec | None = None,
) -> BusRecord:
    """Run one trial as the distributed network on loopback and record it to ``out``.

    ``notify`` gets the remarks due once the inputs are checked (where the live view is).
    A KeyboardInterrupt (Ctrl-C) propagates; ``out`` then holds the frames recorded so far.
    """
    from crn_hil.io.bus.processes import record_distributed
    from crn_hil.io.log.reader import bus_report, trial_result_from_log

    parent = out.resolve().parent
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise RecordingError(
            f"cannot write {out}: {parent} is not a writable directory; create it first"
        )
    t0 = time.perf_counter()
    info, _ = _planned_info(scenario, seed, policy, params, interference, "distributed")
    if bus.serve_port is not None and notify is not None:
        notify(f"live view: open ws://127.0.0.1:{bus.serve_port} in Foxglove")
    with progress(scenario.run.frames) as update:
        res = record_distributed(
            info, out, force=log.force, chunk_size=log.chunk_size, compression=log.compression,
            views_on=log.views_on, realtime=bus.realtime, listen=bus.listen,
            frame_timeout_s=bus.frame_timeout_s, progress=update, start=bus.start,
            serve_port=bus.serve_port,
        )  # fmt: skip
    wall = time.perf_counter() - t0
    rep = bus_report(out)
    if summary_json:
        write_summary(summary_json, _summary(scenario, seed, trial_result_from_log(out), info))
    return BusRecord(
        out, scenario, policy, seed, len(res.pids), res.endpoint, res.frames, res.run_wall_s,
        wall, bus.realtime, rep,
    )  # fmt: skip
