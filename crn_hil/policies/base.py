"""The policy interface: a coordinator half and a node half, talking only through Feedback.

Life cycle (per trial): ``CoordinatorHalf.reset`` returns the messages for frame 0; each
frame every ``NodeHalf.select`` picks a channel from its inbox, the node's estimate goes to
``NodeHalf.update``, and ``CoordinatorHalf.update`` sees every estimate plus the fused
state and returns the messages for the next frame. The halves share no objects, so the
distributed run can put them in different processes unchanged.

A node aims its range gate and beam itself (``crn_hil.tracking.local.LocalTrack``, its own
track); a node half adds to that only what its policy gives it: ``target_cue``, a target
fix from the CC's feedback (counted like any feedback), and it may read the node's own
track (``own_track``, handed over by the node before frame 0).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from crn_hil.messages import Feedback, NodeEstimate, TrackState
from crn_hil.tracking.local import LocalTrack, TargetCue
from crn_hil.tracking.tracker import Tracker


@dataclass(frozen=True)
class Param:
    """One policy parameter: its default, what it means and the values it allows.

    A given value is converted to the default's type; it must be finite and lie in
    [``low``, ``high``] (``low`` itself excluded when ``low_open``; ``None`` = unbounded).
    """

    default: int | float
    doc: str
    low: int | float | None = None
    high: int | float | None = None
    low_open: bool = False

    def allows(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        return self.high is None or value <= self.high

    def range_text(self) -> str:
        """The allowed range as the error messages state it, e.g. ``> 0.0, <= 1.0``."""
        low = "none" if self.low is None else f"{'>' if self.low_open else '>='} {self.low}"
        return low + ("" if self.high is None else f", <= {self.high}")


@dataclass(frozen=True, eq=False)
class PolicySetup:
    """What both halves know before frame 0 (public network facts, not measurements)."""

    nodes: int
    channels: int
    frames: int
    node_positions_m: np.ndarray
    wavelengths_m: np.ndarray
    echo_power_coef: float  # P_hat = coef * lambda^2 / r^4 (radar equation, known RCS)
    frame_s: float
    prior_state: np.ndarray
    prior_sigma: np.ndarray
    process_noise: float
    shared_seed: int = 0  # handed to every half before frame 0
    params: dict[str, Any] = field(default_factory=dict)

    def new_tracker(self) -> Tracker:
        """A CV EKF from the scenario's prior cue, predicted to mid-frame 0 (the CC's and
        every node's own)."""
        tracker = Tracker(
            self.node_positions_m,
            self.prior_state,
            self.prior_sigma,
            self.frame_s,
            self.process_noise,
        )
        tracker.predict()
        return tracker

    def predicted_echo_w(self, ranges_m: np.ndarray) -> np.ndarray:
        """(M, N) echo power the radar equation predicts from estimated ranges."""
        r = np.maximum(np.asarray(ranges_m, dtype=float), 1.0)
        return self.echo_power_coef * self.wavelengths_m[None, :] ** 2 / r[:, None] ** 4


@dataclass(frozen=True, eq=False)
class TruthAhead:
    """What a policy that ``needs_truth`` (the oracle, and only it) is handed of frame
    ``frame`` before the frame happens: the (M, N) true per-sample main-beam SINR and the
    true target position (m) at its mid-frame."""

    frame: int
    sinr: np.ndarray
    target_m: np.ndarray


#: the kind of the uncounted, empty message a CC half sends every node for the first frame
#: its exploration has committed in (:func:`commit_notices`): how a policy reports its
#: commit frame, the same in-process and over the bus, to the run's metrics
COMMIT_KIND = "commit"


def commit_notices(frame: int, nodes: int) -> list[Feedback]:
    """The commit notices for ``frame``, one per node; no values, not counted in F_a."""
    return [Feedback(frame, m, COMMIT_KIND, (), counted=False) for m in range(nodes)]


class CoordinatorHalf(ABC):
    """The part of a policy the CC runs."""

    #: the oracle alone is handed the truth of the next frame (``TruthAhead``)
    needs_truth: bool = False
    #: the first frame played on the committed matching once an exploration phase has
    #: ended (sent as :func:`commit_notices` for that frame); None before it, and always
    #: for a policy without one
    commit_frame: int | None = None

    @abstractmethod
    def reset(self, setup: PolicySetup, rng: np.random.Generator) -> list[Feedback]:
        """Start a trial; return the messages nodes use in frame 0."""

    @abstractmethod
    def update(
        self,
        frame: int,
        estimates: Sequence[NodeEstimate],
        state: TrackState,
        truth_next: TruthAhead | None = None,
    ) -> list[Feedback]:
        """After frame ``frame``: learn from the estimates, return messages for frame + 1."""


class NodeHalf(ABC):
    """The part of a policy node ``node`` runs."""

    #: the node's own track (read only), handed over by the node before frame 0
    own_track: LocalTrack | None = None

    @abstractmethod
    def reset(self, setup: PolicySetup, node: int, rng: np.random.Generator) -> None: ...

    @abstractmethod
    def select(self, frame: int, inbox: Sequence[Feedback]) -> int:
        """The channel to transmit in during ``frame``; ``inbox`` holds this frame's messages."""

    def update(self, estimate: NodeEstimate) -> None:  # noqa: B027 - optional hook
        """Learn from this node's own estimate of the frame just processed."""

    def attach(self, track: LocalTrack) -> None:
        """Take the node's own track (a half reads it, never changes it)."""
        self.own_track = track

    def target_cue(self, frame: int) -> TargetCue | None:
        """The target fix this half holds from the CC's feedback, after ``select`` of
        ``frame`` (None: the policy gives the node none)."""
        return None


class SilentCoordinatorHalf(CoordinatorHalf):
    """A coordinator half that sends nothing (fully decentralised policies)."""

    def reset(self, setup: PolicySetup, rng: np.random.Generator) -> list[Feedback]:
        return []

    def update(self, frame, estimates, state, truth_next=None) -> list[Feedback]:
        return []


def inbox_of_kind(inbox: Sequence[Feedback], kind: str) -> Feedback | None:
    for msg in inbox:
        if msg.kind == kind:
            return msg
    return None
