"""Oracle: the best matching on the true SINR of each frame, and the true target position
(truth; nothing counted).

The CC half is handed the truth of the next frame (``TruthAhead``) and sends every node its
channel of the best matching and the true target position at mid-frame; both uncounted
(truth, not feedback a real network could send). A node aims its gate and beam from its
own track like every node; the true position is its cue to re-acquire a lost track
(``target_cue``), so the oracle knows what the paper's oracle knows, the true SINR and the
target position.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from crn_hil.messages import Feedback
from crn_hil.policies.base import CoordinatorHalf, NodeHalf, PolicySetup, inbox_of_kind
from crn_hil.policies.matching import best_matching
from crn_hil.tracking.local import TargetCue

CHANNEL_KIND = "oracle-channel"
TARGET_KIND = "oracle-target"


class OracleCoordinatorHalf(CoordinatorHalf):
    needs_truth = True

    def reset(self, setup: PolicySetup, rng: np.random.Generator) -> list[Feedback]:
        self.setup = setup
        return []

    def update(self, frame, estimates, state, truth_next=None) -> list[Feedback]:
        if truth_next is None:
            return []
        pick = best_matching(truth_next.sinr)
        target = tuple(float(v) for v in truth_next.target_m)
        k = truth_next.frame
        return [
            msg
            for m, c in enumerate(pick)
            for msg in (
                Feedback(k, m, CHANNEL_KIND, (float(c),), counted=False),
                Feedback(k, m, TARGET_KIND, target, counted=False),
            )
        ]


class OracleNodeHalf(NodeHalf):
    def reset(self, setup: PolicySetup, node: int, rng: np.random.Generator) -> None:
        self.node = node
        self.cue: TargetCue | None = None

    def select(self, frame: int, inbox: Sequence[Feedback]) -> int:
        target = inbox_of_kind(inbox, TARGET_KIND)
        self.cue = None if target is None else TargetCue(frame, np.array(target.values))
        msg = inbox_of_kind(inbox, CHANNEL_KIND)
        return int(msg.values[0]) if msg is not None else self.node

    def target_cue(self, frame: int) -> TargetCue | None:
        return self.cue
