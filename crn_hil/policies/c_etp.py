"""C-ETP: the shared exploration, then the CC's estimated M x N reward matrix every frame.

After the commit the CC keeps estimating W and sends the whole matrix to every node each
frame (M*N counted values per node per frame); every node solves the same assignment on it,
so the nodes agree and never collide. The CC's estimate is model-based so it follows the
target and the interference: ``W_mn(k+1) = P_hat_m(k+1) / L_mn(k)`` with ``P_hat`` the
radar-equation echo power at the fused track's predicted range and ``L_mn`` the
interference-plus-noise level node m sensed in channel n by passive listening (every node
reports it for every channel each frame), exponentially averaged (``tracking_alpha``).
This is the SINR every edge would have now, node by node, so it needs no ordering
assumption; listening covers every channel every frame, while the echo SINR is measured
only on the channel in use.

The matrix carries no target state a node could aim with: the nodes aim their gates and
beams from their own tracks. With ``send_position`` the CC also sends the fused target
position every frame after the commit (2 more counted values per node,
``crn_hil.policies.target_fix``), which a node whose own track is lost re-acquires on.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from crn_hil.messages import Feedback, NodeEstimate, TrackState
from crn_hil.policies.base import Param, inbox_of_kind
from crn_hil.policies.etc_exploration import (
    EXPLORATION_PARAMS,
    ExplorationCoordinatorHalf,
    ExplorationNodeHalf,
)
from crn_hil.policies.matching import best_matching
from crn_hil.policies.target_fix import fix_in, fix_messages
from crn_hil.tracking.local import TargetCue

MATRIX_KIND = "reward-matrix"

PARAMS = EXPLORATION_PARAMS | {
    "tracking_alpha": Param(
        0.2,
        "exponential-average weight of each new passive-listening level",
        low=0.0,
        high=1.0,
        low_open=True,
    ),
    "send_position": Param(
        0,
        "1: also send the fused target position after the commit (2 counted values per node "
        "per frame); a node that lost the target re-acquires on it",
        low=0,
        high=1,
    ),
}


def predicted_ranges(setup, state: TrackState, ahead_frames: float) -> np.ndarray:
    """(M,) range from every node to the fused position extrapolated ``ahead_frames``."""
    pos = np.array(state.position_m) + np.array(state.velocity_mps) * setup.frame_s * ahead_frames
    return np.hypot(pos[0] - setup.node_positions_m[:, 0], pos[1] - setup.node_positions_m[:, 1])


class CEtpCoordinatorHalf(ExplorationCoordinatorHalf):
    def reset(self, setup, rng) -> list[Feedback]:
        self.level = np.zeros((setup.nodes, setup.channels))  # I + noise, EMA, per edge
        return super().reset(setup, rng)

    def update(
        self,
        frame: int,
        estimates: Sequence[NodeEstimate],
        state: TrackState,
        truth_next=None,
    ) -> list[Feedback]:
        alpha = float(self.params["tracking_alpha"])
        for e in estimates:
            sensed = np.asarray(e.sensed_power_w, dtype=float)
            row = self.level[e.node]
            self.level[e.node] = np.where(row > 0, (1 - alpha) * row + alpha * sensed, sensed)
        return super().update(frame, estimates, state, truth_next)

    def on_commit(self, frame, estimates, state) -> list[Feedback]:
        return self._matrix_messages(frame, state)

    def after_commit(
        self, frame: int, estimates: Sequence[NodeEstimate], state: TrackState
    ) -> list[Feedback]:
        return self._matrix_messages(frame, state)

    def _matrix_messages(self, frame: int, state: TrackState) -> list[Feedback]:
        p_hat = self.setup.predicted_echo_w(predicted_ranges(self.setup, state, 1.0))
        w = tuple(float(v) for v in (p_hat / np.maximum(self.level, 1e-300)).ravel())
        out = [Feedback(frame + 1, m, MATRIX_KIND, w) for m in range(self.setup.nodes)]
        if self.params["send_position"]:
            out += fix_messages(self.setup, frame, state, with_velocity=False)
        return out


class CEtpNodeHalf(ExplorationNodeHalf):
    def reset(self, setup, node, rng) -> None:
        super().reset(setup, node, rng)
        self.last: int | None = None
        self.fix: TargetCue | None = None

    def target_cue(self, frame: int) -> TargetCue | None:
        return self.fix

    def after_commit(self, frame: int, inbox) -> int:
        if self.params["send_position"]:  # the fix is the policy's only when it sends one
            self.fix = fix_in(frame, inbox) or self.fix
        msg = inbox_of_kind(inbox, MATRIX_KIND)
        if msg is None:
            return self.committed if self.last is None else self.last
        w = np.array(msg.values).reshape(self.setup.nodes, self.setup.channels)
        self.last = best_matching(w)[self.node]
        return self.last
