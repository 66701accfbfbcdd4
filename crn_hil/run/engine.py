"""Lockstep engine: B independent runs, frame by frame, every actor in this process.

Per frame k, in every run: each node commands its channel (its policy half, from the CC's
release), its range gate and its beam (its own track) -> the emulator builds the IQ ->
nodes estimate and update their own tracks -> the CC fuses and runs its policy half -> the
release of k+1. The actors come from ``RunSetup``, as in a distributed run; an ``observer``
(the recorder) sees every message; metrics use truth only after the frame.

The runs of a batch (any mix of trials, policies and parameters) are independent: each
has its own actors on its own generators, and what they share is read-only or keyed by
frame. Per frame the node signal processing of every run's blocks runs in one batched call
per scenario (``NodeProcessor.process_many`` acts along each block's own axes, so a block's
estimate does not depend on the others in the call); the runs of one trial that are given
no interference source share one synthesised source, and a recorded tape handed to several
runs is read once for all of them. So each run's result and messages are those of the run
alone (``run_trial``, which is a batch of one).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from crn_hil.messages import Feedback, IQBlock, NodeCommand, NodeEstimate, TrackState
from crn_hil.rf.emulator import EmulatorOutput, FrameCache
from crn_hil.rf.geometry import Geometry, make_geometry
from crn_hil.rf.interference import InterferenceSource, SynthesizedInterference, TapeFrame
from crn_hil.run.metrics import TrialResult, frame_metrics
from crn_hil.run.node import take_estimates
from crn_hil.run.setup import RunSetup
from crn_hil.scenario import Scenario

__all__ = [
    "FrameRecord",
    "Observer",
    "RunInputs",
    "TrialResult",
    "batches",
    "run_batch",
    "run_trial",
]

Progress = Callable[[int], None] | None

#: what the runs of one lockstep batch may hold at once (the default batch size)
BATCH_MEMORY_BYTES = 512 << 20
#: blocks per node-processing call at most (a run's blocks are never split): on the paper
#: profile 10 blocks a call cost the same per block as 5, and 35 about 1.5x as much (the
#: work arrays leave the cache; benchmarks/bench_batch.py)
DSP_BLOCKS = 10


@dataclass
class FrameRecord:
    """Everything that happened in one frame (what an observer is handed)."""

    frame: int
    channels: tuple[int, ...]
    commands: tuple[NodeCommand, ...]
    inbox: list[Feedback]
    emulated: EmulatorOutput
    estimates: list[NodeEstimate]
    state: TrackState
    metrics: dict[str, Any]


class Observer(Protocol):
    def on_frame(self, record: FrameRecord) -> None: ...


@dataclass(frozen=True, eq=False)
class RunInputs:
    """One run of a batch: ``policy_id`` with ``params`` on ``scenario``, trial seed ``seed``.

    ``source``: the interference (default synthesised from the seed; one source may serve
    several runs of a batch, e.g. a recording's tape for every policy replayed on it);
    ``geometry`` (default drawn from the seed) lets a replay keep the recorded node
    positions and target path; ``observer`` sees the run's every frame."""

    scenario: Scenario
    policy_id: str
    seed: int
    trial: int = 0
    params: dict[str, Any] | None = None
    source: InterferenceSource | None = None
    geometry: Geometry | None = None
    observer: Observer | None = None


class _RecentFrames:
    """One source's frames served to several runs in lockstep: each frame is made once
    and kept while a run may still ask for it (the oracle's emulator looks one ahead)."""

    def __init__(self, source: InterferenceSource):
        self.source = source
        self._kept = FrameCache(back=2)

    def frame(self, k: int) -> TapeFrame:
        return self._kept.get(k, lambda: self.source.frame(k))


class _Run:
    """A run's live actors between frames, and what it has produced so far."""

    def __init__(self, inputs: RunInputs, draws: FrameCache):
        s = inputs.scenario
        setup = RunSetup.build(s, inputs.policy_id, inputs.seed, inputs.params, inputs.geometry)
        self.scenario = s
        self.frames = setup.frames
        self.observer = inputs.observer
        self.emulator = setup.emulator(inputs.source, draws)
        self.nodes = setup.nodes()
        self.cc = setup.coordinator()
        self.release = self.cc.start(self.emulator.first_truth())
        self.result = TrialResult(inputs.policy_id, inputs.trial, inputs.seed, setup.params)
        self._commands: tuple[NodeCommand, ...] = ()
        self._emulated = None

    def emulate(self, k: int) -> list[IQBlock]:
        """Frame ``k``'s commands and IQ; returns the blocks for the node processing."""
        release = self.release
        self._commands = tuple(node.command(k, release.for_node(node.id)) for node in self.nodes)
        self._emulated = self.emulator.step(k, self._commands)
        return self._emulated.output.blocks

    def conclude(self, k: int, measured: Sequence[NodeEstimate]) -> None:
        """The rest of frame ``k`` from the nodes' measured estimates: own tracks and
        policy halves, the CC, the metrics, the observer."""
        emulated, commands = self._emulated, self._commands
        out = emulated.output
        estimates = take_estimates(self.nodes, measured)
        state, next_release = self.cc.step(k, estimates, emulated.truth_next)
        inbox = list(self.release.inbox)
        channels = tuple(c.channel for c in commands)
        metrics = frame_metrics(self.scenario, out.truth, estimates, state, inbox, channels)
        self.result.append(metrics)
        if self.observer is not None:
            record = FrameRecord(k, channels, commands, inbox, out, estimates, state, metrics)
            self.observer.on_frame(record)
        self.release = next_release
        self._emulated = None
        if k + 1 == self.frames:
            self.result.finish()


def _sources(runs: Sequence[RunInputs]) -> list[tuple[RunInputs, FrameCache]]:
    """The runs with every source filled in, each with its receiver draws: a given source
    served through one frame cache per source object; runs of one trial without a source
    (same scenario, seed and geometry) on one synthesised source, with the geometry it was
    drawn on. Runs on one source with one scenario and seed share their receiver draws."""
    given: dict[int, _RecentFrames] = {}
    made: list[tuple[Scenario, int, Geometry | None, Geometry, _RecentFrames]] = []
    out = []
    for r in runs:
        if r.source is not None:
            cache = given.setdefault(id(r.source), _RecentFrames(r.source))
            out.append(_with(r, cache, r.geometry))
            continue
        same = [m for m in made if m[1] == r.seed and m[2] is r.geometry and m[0] == r.scenario]
        if not same:
            geometry = r.geometry if r.geometry is not None else make_geometry(r.scenario, r.seed)
            cache = _RecentFrames(SynthesizedInterference(r.scenario, r.seed, geometry))
            same = [(r.scenario, r.seed, r.geometry, geometry, cache)]
            made += same
        out.append(_with(r, same[0][4], same[0][3]))
    draws: list[tuple[InterferenceSource, int, Scenario, FrameCache]] = []
    paired = []
    for r in out:
        hit = [d for d in draws if d[0] is r.source and d[1] == r.seed and d[2] == r.scenario]
        if not hit:
            hit = [(r.source, r.seed, r.scenario, FrameCache())]
            draws += hit
        paired.append((r, hit[0][3]))
    return paired


def _with(r: RunInputs, source: InterferenceSource, geometry: Geometry | None) -> RunInputs:
    return RunInputs(
        r.scenario, r.policy_id, r.seed, r.trial, r.params, source, geometry, r.observer
    )


def _lockstep(runs: Sequence[tuple[RunInputs, FrameCache]], progress: Progress) -> list:
    """Step ``runs`` together to the end of the longest; their results in order."""
    live = [_Run(r, draws) for r, draws in runs]
    results = [run.result for run in live]
    # one processor per distinct scenario: the node processing depends only on it
    groups: list[tuple[Scenario, Any, list[_Run]]] = []
    for run in live:
        for scenario, _, members in groups:
            if scenario == run.scenario:
                members.append(run)
                break
        else:
            groups.append((run.scenario, run.nodes[0].processor, [run]))
    for k in range(max(run.frames for run in live)):
        for _, processor, members in groups:
            active = [run for run in members if k < run.frames]
            for part in _dsp_parts(active):
                blocks = [b for run in part for b in run.emulate(k)]
                measured = processor.process_many(blocks)
                at = 0
                for run in part:
                    n = len(run.nodes)
                    run.conclude(k, measured[at : at + n])
                    at += n
                    if progress is not None:
                        progress(1)
    return results


def _dsp_parts(runs: list[_Run]) -> list[list[_Run]]:
    """``runs`` cut into consecutive groups of about ``DSP_BLOCKS`` blocks (at least one
    run each): one ``process_many`` call per group."""
    parts: list[list[_Run]] = []
    blocks = DSP_BLOCKS
    for run in runs:
        if blocks + len(run.nodes) > DSP_BLOCKS:
            parts.append([])
            blocks = 0
        parts[-1].append(run)
        blocks += len(run.nodes)
    return parts


def _run_bytes(s: Scenario) -> int:
    """What a run holds while it steps (its actors, about 1 MiB on the paper profile, and
    a frame's cubes as they pass through the emulator and the node processing)."""
    cube = s.network.nodes * 2 * s.radar.dwell_pulses * s.radar.gate_samples * 8
    return (1 << 20) + 4 * cube


def _shared_bytes(s: Scenario) -> int:
    """What the runs of one trial share: two frames of receiver draws, three tape frames."""
    r = s.radar
    cube = s.network.nodes * 2 * r.dwell_pulses * r.gate_samples * 8
    tape = s.channels.count * 2 * r.dwell_pulses * r.gate_samples * 4
    return 2 * cube + 3 * tape


def batches(
    runs: Sequence[tuple[RunInputs, FrameCache]],
    batch: int | None = None,
    memory_bytes: int = BATCH_MEMORY_BYTES,
) -> list[list[tuple[RunInputs, FrameCache]]]:
    """``runs`` (with their receiver draws) cut into consecutive batches that step
    together: ``batch`` runs each, or by default as many as fit in ``memory_bytes`` by
    what each run and each trial's shared frames hold (every run of the paper profile
    fits; at least one run a batch)."""
    out: list[list[tuple[RunInputs, FrameCache]]] = []
    used, seen = 0, set()
    for run, draws in runs:
        cost = _run_bytes(run.scenario)
        if id(draws) not in seen:
            cost += _shared_bytes(run.scenario)
        if not out:
            full = True
        elif batch is not None:
            full = len(out[-1]) >= batch
        else:
            full = used + cost > memory_bytes
        if full:
            out.append([])
            used, seen = _run_bytes(run.scenario) + _shared_bytes(run.scenario), set()
        else:
            used += cost
        out[-1].append((run, draws))
        seen.add(id(draws))
    return out


def run_batch(
    runs: Sequence[RunInputs],
    progress: Callable[[int], None] | None = None,
    batch: int | None = None,
) -> list[TrialResult]:
    """The results of ``runs`` (independent of each other), in their order; each is
    bit-identical to running it alone. ``batch``: at most this many runs step together
    (default: as many as fit in ``BATCH_MEMORY_BYTES``; 1 runs them one after the other).
    ``progress`` gets 1 per frame of each run."""
    out: list[TrialResult] = []
    for part in batches(_sources(runs), None if batch is None else max(1, int(batch))):
        out += _lockstep(part, progress)
    return out


def run_trial(
    scenario: Scenario,
    policy_id: str,
    seed: int,
    trial: int = 0,
    params: dict[str, Any] | None = None,
    source: InterferenceSource | None = None,
    observer: Observer | None = None,
    progress: Callable[[int], None] | None = None,
    geometry: Geometry | None = None,
) -> TrialResult:
    """Run one trial of ``policy_id`` on ``scenario`` with trial seed ``seed``.

    ``geometry`` (default: drawn from ``seed``) lets a replay keep the recorded node
    positions and target path while ``seed`` changes the noise and the policies' draws."""
    inputs = RunInputs(scenario, policy_id, seed, trial, params, source, geometry, observer)
    return run_batch([inputs], progress, batch=1)[0]
