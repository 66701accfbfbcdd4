"""The CC's watch on its own track: when it is lost, and its restart from the nodes' estimates.

The CC's EKF (crn_hil.tracking.tracker) only updates: a measurement outside its chi-square
gate is rejected. A track that coasts off the target (detections thin out in a turn, and
the constant-velocity prediction leaves the target faster than its covariance grows) then
rejects every later detection and stays lost; with H-ETP it also feeds the lost position
back as the nodes' cue. ``TrackInitiation`` sees only what the CC has — the estimates the
nodes sent and how many of them the update fused — and:

* **loss**: ``REJECTED_FRAMES`` frames in which usable estimates (detected, not collided)
  came and the gate rejected all of them, with no frame between them in which the update
  fused one (frames without usable estimates count neither way: a coasting track is not
  lost for want of data, only when the data contradict it);
* **restart**: in a loss frame, a fix from one node's estimate: its range and monopulse
  angle place the target (position error sigma_r along the line of sight, r sigma_u /
  cos(angle) across it), its radial velocity gives the velocity along the line of sight,
  and across it the velocity is unknown up to the fastest speed the public prior cue allows
  (its speed plus three sigmas of the CC's first state, the prior cue predicted to
  mid-frame 0: within 0.03 % of what the nodes' own search assumes). Only estimates whose
  angle is a main-lobe one (``MAX_FIX_SIN_SIGMA``; a sidelobe echo's angle is widened by
  crn_hil.dsp.main_lobe) give a fix; of those, the one with the smallest position sigma
  (its covariance's largest axis). The fix starts a tentative track, into which the
  frame's other estimates are fused through the filter's own gate; it replaces the CC's
  track once an estimate (of another node in the same frame, or of any node within
  ``CONFIRM_FRAMES``) falls in its gate, and is dropped otherwise (a single false alarm
  does not restart the track).

Every restart is counted (``count``; the run's ``cc_reinitiations`` in the summary) and
flags its frame's ``TrackState.reinitiated``.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from crn_hil.messages import NodeEstimate
from crn_hil.tracking.tracker import SIGMA_FLOOR, Tracker

REJECTED_FRAMES = 3  # loss frames in a row (frames with usable estimates) that lose a track
# A main-lobe angle at the detection threshold (post SINR 13 dB) has sigma 0.012 in sine at
# 30 dB of gain; one the main-lobe check widened has at least 2 lambda / D = 0.22.
MAX_FIX_SIN_SIGMA = 0.05
# Frames a tentative restart waits for a detection its gate accepts: its cross-range
# sigma grows at the fastest speed (215 m/s on the paper's prior: 113 m in 10 frames).
CONFIRM_FRAMES = 10


@dataclass(frozen=True)
class Fix:
    """A target state from node ``node``'s estimate: [x, y, vx, vy] and its covariance
    (4, 4) at the estimate's mid-frame ``frame``."""

    frame: int
    node: int
    state: np.ndarray
    covariance: np.ndarray

    def position_sigma_m(self) -> float:
        """The largest position sigma (m) of the fix."""
        return math.sqrt(float(np.max(np.linalg.eigvalsh(self.covariance[:2, :2]))))


def single_node_fix(estimate: NodeEstimate, node_m: np.ndarray, max_speed_mps: float) -> Fix | None:
    """The fix of one detection from its range, angle off its beam and radial velocity;
    None without a main-lobe angle (``MAX_FIX_SIN_SIGMA``). The sigmas get the filter's
    floors (``SIGMA_FLOOR``), as its measurements do."""
    sigma_r = max(float(estimate.range_sigma_m), float(SIGMA_FLOOR[0]))
    sigma_v = max(float(estimate.velocity_sigma_mps), float(SIGMA_FLOOR[1]))
    u, sigma_u = float(estimate.sin_angle), max(float(estimate.sin_angle_sigma), SIGMA_FLOOR[2])
    if sigma_u > MAX_FIX_SIN_SIGMA or abs(u) >= 1.0:
        return None
    r = float(estimate.range_m)
    bearing = estimate.pointing_rad + math.asin(u)
    los = np.array([math.cos(bearing), math.sin(bearing)])
    across = np.array([-los[1], los[0]])
    sigma_across = r * sigma_u / math.sqrt(1.0 - u * u)
    state = np.concatenate([node_m + r * los, float(estimate.radial_velocity_mps) * los])
    cov = np.zeros((4, 4))
    cov[:2, :2] = sigma_r**2 * np.outer(los, los)
    cov[:2, :2] += sigma_across**2 * np.outer(across, across)
    cov[2:, 2:] = sigma_v**2 * np.outer(los, los)
    cov[2:, 2:] += max_speed_mps**2 * np.outer(across, across)
    return Fix(estimate.frame, estimate.node, state, cov)


class TrackInitiation:
    """Watches the CC's ``tracker`` frame by frame (``watch``) and restarts it when lost."""

    def __init__(self, tracker: Tracker):
        self.tracker = tracker
        x, p = tracker.state, tracker.covariance
        #: the fastest the target can fly: the CC's first state (the public prior cue,
        #: predicted to mid-frame 0) plus three sigmas of its velocity
        self.max_speed_mps = math.hypot(x[2], x[3]) + 3.0 * math.sqrt(max(p[2, 2], p[3, 3]))
        self.rejected = 0  # loss frames since the last frame that fused an estimate
        self.tentative: Tracker | None = None  # a restart waiting for its confirmation
        self.tentative_frame = 0  # the frame of its fix
        self.count = 0  # restarts so far

    def _best_fix(self, usable: Sequence[NodeEstimate]) -> Fix | None:
        fixes = [
            single_node_fix(e, self.tracker.nodes_m[e.node], self.max_speed_mps) for e in usable
        ]
        fixes = [f for f in fixes if f is not None]
        return min(fixes, key=Fix.position_sigma_m, default=None)

    def _start_tentative(self, fix: Fix, usable: Sequence[NodeEstimate]) -> bool:
        """A tentative track at ``fix``, updated with the frame's other estimates; True if
        one of them confirms it at once (two nodes agree)."""
        self.tentative = copy.deepcopy(self.tracker)
        self.tentative.x, self.tentative.P = fix.state.copy(), fix.covariance.copy()
        self.tentative_frame = fix.frame
        return self.tentative.update([e for e in usable if e.node != fix.node]) > 0

    def _confirm(self) -> bool:
        """The tentative track becomes the CC's track."""
        assert self.tentative is not None
        self.tracker.x, self.tracker.P = self.tentative.x, self.tentative.P
        self.tentative, self.rejected = None, 0
        self.count += 1
        return True

    def watch(self, estimates: Sequence[NodeEstimate], fused: int) -> bool:
        """After a frame's update (``fused`` of ``estimates`` accepted) and before the
        tracker is predicted: count a loss frame, start, confirm or drop a tentative
        restart; True if the track was restarted in this frame."""
        usable = [e for e in estimates if e.detected and not e.collided]
        if fused > 0:
            self.rejected, self.tentative = 0, None
            return False
        if self.tentative is not None:
            if usable and self.tentative.update(usable) > 0:
                return self._confirm()
            frame = max((e.frame for e in estimates), default=self.tentative_frame)
            if frame - self.tentative_frame >= CONFIRM_FRAMES:
                self.tentative = None
        if usable:
            self.rejected += 1
        if usable and self.tentative is None and self.rejected >= REJECTED_FRAMES:
            fix = self._best_fix(usable)
            if fix is not None and self._start_tentative(fix, usable):
                return self._confirm()
        if self.tentative is not None:
            self.tentative.predict()  # to the next mid-frame, with the CC's track
        return False
