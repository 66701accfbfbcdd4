"""Lockstep engine: one trial, frame by frame, every actor in this process.

Per frame k: each node commands its channel (its policy half, from the CC's release), its
range gate and its beam (its own track) -> the emulator builds the IQ -> nodes estimate and
update their own tracks -> the CC fuses and runs its policy half -> the release of k+1.
The actors come from ``RunSetup``, as in a distributed run; an ``observer`` (the recorder)
sees every message; metrics use truth only after the frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from crn_hil.messages import Feedback, NodeCommand, NodeEstimate, TrackState
from crn_hil.rf.emulator import EmulatorOutput
from crn_hil.rf.geometry import Geometry
from crn_hil.rf.interference import InterferenceSource
from crn_hil.run.metrics import TrialResult, frame_metrics
from crn_hil.run.node import process_all
from crn_hil.run.setup import RunSetup
from crn_hil.scenario import Scenario

__all__ = ["FrameRecord", "Observer", "TrialResult", "run_trial"]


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
    run = RunSetup.build(scenario, policy_id, seed, params, geometry)
    emulator, nodes, cc = run.emulator(source), run.nodes(), run.coordinator()
    release = cc.start(emulator.first_truth())
    result = TrialResult(policy_id, trial, seed, run.params)
    for k in range(run.frames):
        commands = tuple(node.command(k, release.for_node(node.id)) for node in nodes)
        channels = tuple(c.channel for c in commands)
        emulated = emulator.step(k, commands)
        out = emulated.output
        estimates = process_all(nodes, out.blocks)
        state, next_release = cc.step(k, estimates, emulated.truth_next)
        inbox = list(release.inbox)
        metrics = frame_metrics(scenario, out.truth, estimates, state, inbox, channels)
        result.append(metrics)
        if observer is not None:
            record = FrameRecord(k, channels, commands, inbox, out, estimates, state, metrics)
            observer.on_frame(record)
        if progress is not None:
            progress(1)
        release = next_release
    result.finish()
    return result
