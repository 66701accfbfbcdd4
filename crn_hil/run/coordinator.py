"""The central coordinator actor: fuses the nodes' estimates, runs the policy's CC half."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from crn_hil.messages import Feedback, NodeEstimate, TrackState
from crn_hil.policies.base import CoordinatorHalf, PolicySetup, TruthAhead
from crn_hil.tracking.initiation import TrackInitiation


@dataclass(frozen=True)
class Release:
    """What the CC hands out before frame ``frame``: the frame's feedback, in the order it
    is sent. That is all the CC sends the nodes; they aim their gates and beams themselves."""

    frame: int
    inbox: tuple[Feedback, ...]

    @classmethod
    def of(cls, frame: int, feedback: Sequence[Feedback]) -> Release:
        """The release of ``frame``; a message the policy addressed to another frame is dropped."""
        return cls(frame, tuple(msg for msg in feedback if msg.frame == frame))

    def for_node(self, node: int) -> list[Feedback]:
        """Node ``node``'s messages, in the order sent."""
        return [msg for msg in self.inbox if msg.node == node]


class Coordinator:
    """``start`` once, then ``step`` per frame: each returns the release of the next frame.

    ``rng`` is the policy half's own generator, handed to it at ``start``."""

    def __init__(self, setup: PolicySetup, policy: CoordinatorHalf, rng: np.random.Generator):
        self.setup = setup
        self.policy = policy
        self.rng = rng
        self.tracker = setup.new_tracker()  # at mid-frame 0
        self.initiation = TrackInitiation(self.tracker)  # restarts the track when lost

    def start(self, truth_0: TruthAhead | None = None) -> Release:
        """Reset the policy half; return frame 0's release. ``truth_0``: the truth of frame
        0, for a policy that ``needs_truth`` (the oracle) and only for it."""
        feedback = self.policy.reset(self.setup, self.rng)
        if self.policy.needs_truth:
            feedback += self.policy.update(-1, [], None, truth_0)
        return Release.of(0, feedback)

    def step(
        self,
        frame: int,
        estimates: Sequence[NodeEstimate],
        truth_next: TruthAhead | None = None,
    ) -> tuple[TrackState, Release]:
        """Fuse frame ``frame`` (the estimates that came, in node order; each angle off the
        beam its node reports); return the fused state and the release of frame + 1."""
        used = self.tracker.update(estimates)
        reinitiated = self.initiation.watch(estimates, used)
        x, p = self.tracker.state, self.tracker.covariance
        state = TrackState(
            frame=frame,
            position_m=(float(x[0]), float(x[1])),
            velocity_mps=(float(x[2]), float(x[3])),
            covariance=tuple(p.ravel().tolist()),
            detections=used,
            reinitiated=reinitiated,
        )
        feedback = self.policy.update(frame, estimates, state, truth_next)
        self.tracker.predict()
        return state, Release.of(frame + 1, feedback)
