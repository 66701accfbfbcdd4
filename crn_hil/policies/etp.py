"""ETP: the shared exploration; Gamma_bar once at commit; then each node on its own track.

After the commit each node predicts ``W^Gamma`` for every node from the target position of
its own track (``NodeHalf.own_track``, crn_hil.tracking.local: range and radial velocity
from its own echo, cross-range from its own monopulse angle, so the position is worse than
the CC's fused one) and takes its own channel of the best matching. Nothing is sent after
Gamma_bar, so the nodes may disagree and collide.
"""

from __future__ import annotations

import numpy as np

from crn_hil.messages import Feedback
from crn_hil.policies.base import inbox_of_kind
from crn_hil.policies.etc_exploration import (
    EXPLORATION_PARAMS,
    ExplorationCoordinatorHalf,
    ExplorationNodeHalf,
)
from crn_hil.policies.h_etp import METRIC_KIND, target_matching

PARAMS = EXPLORATION_PARAMS


class EtpCoordinatorHalf(ExplorationCoordinatorHalf):
    def on_commit(self, frame, estimates, state) -> list[Feedback]:
        metric = tuple(float(v) for v in self.channel_metric())
        return [Feedback(frame + 1, m, METRIC_KIND, metric) for m in range(self.setup.nodes)]


class EtpNodeHalf(ExplorationNodeHalf):
    def reset(self, setup, node, rng) -> None:
        super().reset(setup, node, rng)
        self.metric: np.ndarray | None = None

    def after_commit(self, frame: int, inbox) -> int:
        msg = inbox_of_kind(inbox, METRIC_KIND)
        if msg is not None:
            self.metric = np.array(msg.values)
        if self.metric is None:
            return self.committed
        assert self.own_track is not None, "the node hands its track over before frame 0"
        return target_matching(self.setup, self.own_track.state[:2], self.metric)[self.node]
