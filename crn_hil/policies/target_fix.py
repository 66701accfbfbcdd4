"""The target fix a CC feeds back (H-ETP; C-ETP with ``send_position``), and what a node
keeps of it.

The fix is the fused target position predicted to the middle of the frame it is for (2
counted values per node) and, where the policy sends it, the fused velocity (2 more
counted values). A node holds the last fix it got: it extrapolates it only with a velocity
that came with it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from crn_hil.messages import Feedback, TrackState
from crn_hil.policies.base import PolicySetup, inbox_of_kind
from crn_hil.tracking.local import TargetCue

POSITION_KIND = "target-position"


def fix_messages(
    setup: PolicySetup, frame: int, state: TrackState, with_velocity: bool
) -> list[Feedback]:
    """The fix for frame + 1 to every node, from the CC's state after ``frame``."""
    pos = np.array(state.position_m) + np.array(state.velocity_mps) * setup.frame_s
    values = (float(pos[0]), float(pos[1]))
    if with_velocity:
        values += tuple(float(v) for v in state.velocity_mps)
    return [Feedback(frame + 1, m, POSITION_KIND, values) for m in range(setup.nodes)]


def fix_in(frame: int, inbox: Sequence[Feedback]) -> TargetCue | None:
    """The fix in ``frame``'s inbox, if one came."""
    msg = inbox_of_kind(inbox, POSITION_KIND)
    if msg is None:
        return None
    v = np.array(msg.values)
    return TargetCue(frame, v[:2], v[2:4] if v.size >= 4 else None)
