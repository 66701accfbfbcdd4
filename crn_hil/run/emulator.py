"""The emulator actor: the RF front end's frame, plus what the run asks of it around that.

Around ``crn_hil.rf.emulator.Emulator.step`` it checks the nodes' commands, holds a node
that sent none (it left the run) on its last command, and produces the truth of the next
frame (true SINR, target position) for a policy that ``needs_truth`` (the oracle; nothing
else sees truth before a frame is done).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from crn_hil.errors import PolicyError
from crn_hil.messages import NodeCommand
from crn_hil.policies.base import TruthAhead
from crn_hil.rf.emulator import Emulator, EmulatorOutput
from crn_hil.rf.geometry import frame_mid_s


@dataclass(frozen=True, eq=False)
class EmulatorStep:
    output: EmulatorOutput
    truth_next: TruthAhead | None  # of frame + 1; None unless the policy needs it


class EmulatorActor:
    """``first_truth`` before frame 0, then ``step`` per frame, frames in order."""

    def __init__(self, emulator: Emulator, policy_id: str, needs_truth: bool):
        self.emulator = emulator
        self.policy_id = policy_id
        self.needs_truth = needs_truth
        self.frames = emulator.s.run.frames
        # before any command: channel 0, gate at 0, beam along the array's rest direction
        self.last = [
            NodeCommand(-1, m, 0, 0, float(b)) for m, b in enumerate(emulator.geo.boresight_rad)
        ]

    def first_truth(self) -> TruthAhead | None:
        """The truth of frame 0 if the policy needs it, else None."""
        return self._truth(0) if self.needs_truth else None

    def _truth(self, frame: int) -> TruthAhead:
        emu = self.emulator
        target = emu.geo.target_at(frame_mid_s(emu.s, frame))
        return TruthAhead(frame, emu.true_sinr(frame), np.asarray(target, dtype=float))

    def step(self, frame: int, commands: Sequence[NodeCommand | None]) -> EmulatorStep:
        """Every node's IQ for ``frame``: ``commands[m]`` is node m's channel, gate start
        (samples) and beam direction, None for a node that sent none (its front end is
        taken as stuck on its last command)."""
        held = [self.last[m] if c is None else c for m, c in enumerate(commands)]
        _check_commands(held, self.emulator.s, self.policy_id, frame)
        self.last = held
        out = self.emulator.step(
            frame,
            [c.channel for c in held],
            [c.gate_start for c in held],
            [c.pointing_rad for c in held],
        )
        nxt = None
        if self.needs_truth and frame + 1 < self.frames:
            nxt = self._truth(frame + 1)
        return EmulatorStep(out, nxt)


def _check_commands(commands: Sequence[NodeCommand], s, policy_id: str, frame: int) -> None:
    n, top = s.channels.count, s.pri_samples - s.radar.gate_samples
    for m, c in enumerate(commands):
        if not 0 <= c.channel < n:
            raise PolicyError(
                f"policy {policy_id} chose channel {c.channel} for node {m} in frame {frame} "
                f"(channels are 0..{n - 1}): a bug in the policy"
            )
        if not (0 <= c.gate_start <= top and math.isfinite(c.pointing_rad)):
            raise PolicyError(
                f"node {m} asked for gate start {c.gate_start} and beam {c.pointing_rad} rad "
                f"in frame {frame} (gate starts are 0..{top}, the beam a finite angle): "
                "a bug in the node's aim"
            )
