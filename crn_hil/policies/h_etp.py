"""H-ETP, as the paper's algorithm: the shared exploration; Gamma_bar once at commit; then
the fused target position every ``feedback_period`` frames.

At the commit the CC sends the channel metric Gamma_bar (N counted values) to every node.
From then on, every ``feedback_period`` frames, it sends the fused target position
predicted to the middle of the frame it is for (2 counted values per node,
``crn_hil.policies.target_fix``); with ``send_velocity`` it adds the fused velocity (2
more counted values). The nodes hold the last fix (extrapolated only with a velocity that
came with it) and each builds ``W^Gamma = P_hat_m * Gamma_n`` for every node from the
ranges to that fix and takes its own channel of the best matching; all nodes hold the
same fix and the same Gamma_bar, so they agree. The fix is also the node's cue to
re-acquire the target when its own track is lost (``target_cue``); the gate and the beam
otherwise come from the node's own track, which is fresher than a held fix.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from crn_hil.messages import Feedback, NodeEstimate, TrackState
from crn_hil.policies.base import Param, PolicySetup, inbox_of_kind
from crn_hil.policies.etc_exploration import (
    EXPLORATION_PARAMS,
    ExplorationCoordinatorHalf,
    ExplorationNodeHalf,
)
from crn_hil.policies.matching import best_matching
from crn_hil.policies.target_fix import POSITION_KIND, fix_in, fix_messages
from crn_hil.tracking.local import TargetCue

METRIC_KIND = "channel-metric"

PARAMS = EXPLORATION_PARAMS | {
    "feedback_period": Param(1, "frames between target-position messages after commit", low=1),
    "send_velocity": Param(
        0,
        "1: send the fused velocity with each position (2 more counted values); the nodes "
        "extrapolate the held fix with it",
        low=0,
        high=1,
    ),
}


def target_matching(setup: PolicySetup, position: np.ndarray, metric: np.ndarray) -> tuple:
    """The best matching on W^Gamma = P_hat(ranges from ``position``) * Gamma_bar."""
    r = np.hypot(
        position[0] - setup.node_positions_m[:, 0], position[1] - setup.node_positions_m[:, 1]
    )
    return best_matching(setup.predicted_echo_w(r) * metric[None, :])


class HEtpCoordinatorHalf(ExplorationCoordinatorHalf):
    def on_commit(self, frame, estimates, state) -> list[Feedback]:
        metric = tuple(float(v) for v in self.channel_metric())
        out = [Feedback(frame + 1, m, METRIC_KIND, metric) for m in range(self.setup.nodes)]
        return out + self._fix(frame, state)

    def after_commit(
        self, frame: int, estimates: Sequence[NodeEstimate], state: TrackState
    ) -> list[Feedback]:
        period = int(self.params["feedback_period"])
        if (frame + 1 - self.commit_frame) % period:
            return []
        return self._fix(frame, state)

    def _fix(self, frame: int, state: TrackState) -> list[Feedback]:
        return fix_messages(self.setup, frame, state, bool(self.params["send_velocity"]))


class HEtpNodeHalf(ExplorationNodeHalf):
    def reset(self, setup, node, rng) -> None:
        super().reset(setup, node, rng)
        self.metric: np.ndarray | None = None
        self.fix: TargetCue | None = None

    def after_commit(self, frame: int, inbox) -> int:
        msg = inbox_of_kind(inbox, METRIC_KIND)
        if msg is not None:
            self.metric = np.array(msg.values)
        self.fix = fix_in(frame, inbox) or self.fix
        if self.metric is None or self.fix is None:
            return self.committed
        position = self.fix.position_at(frame, self.setup.frame_s)
        return target_matching(self.setup, position, self.metric)[self.node]

    def target_cue(self, frame: int) -> TargetCue | None:
        return self.fix


__all__ = ["POSITION_KIND", "HEtpCoordinatorHalf", "HEtpNodeHalf", "target_matching"]
