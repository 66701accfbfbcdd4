"""A run's metrics: per frame from the emulator's truth and the actors' messages, per run
the convergence, commit and consistency figures. Truth enters only here, after the frame is
done; the in-process engine and the bus recorder compute the same values with these
functions, and a recording's metrics give the same run-level values back
(``TrialResult.finish``).

Every value is finite or None by construction: a covariance that is not positive definite
gives no NEES rather than an overflow, and ratios are taken only over frames that have a
denominator.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from crn_hil.messages import Feedback, NodeEstimate, TrackState
from crn_hil.policies.base import COMMIT_KIND
from crn_hil.policies.matching import best_matching, utility
from crn_hil.rf.emulator import FrameTruth
from crn_hil.run.convergence import TOLERANCE_1DB, convergence_frame
from crn_hil.scenario import Scenario

#: chi-square quantile p = 0.99 with 4 degrees of freedom (the CC state x, y, vx, vy): a
#: consistent filter's NEES exceeds it in 1 % of frames
CHI2_99_4DOF = 13.276704135987622
#: smallest eigenvalue of a covariance, relative to its largest, that still counts as
#: positive definite for the NEES
_MIN_CONDITION = 1e-15


@dataclass
class TrialResult:
    """One (trial, policy) run: the per-frame metrics as lists, and run-level values."""

    policy: str
    trial: int
    seed: int
    params: dict[str, Any]
    per_frame: dict[str, list] = field(default_factory=dict)
    extras: dict[str, Any] = field(default_factory=dict)  # run-level values (e.g. convergence)

    def append(self, metrics: dict[str, Any]) -> None:
        for k, v in metrics.items():
            self.per_frame.setdefault(k, []).append(v)

    def finish(self) -> None:
        """Add the run-level values once every frame is appended (keys in the README)."""
        self.extras.update(run_level(self.per_frame))


def run_level(pf: dict[str, list]) -> dict[str, Any]:
    """The run-level values of a run's per-frame metrics ``pf``."""
    u, u_star = pf["utility"], pf["optimal_utility"]
    commit = commit_frame(pf.get("commit"))
    out: dict[str, Any] = {
        "convergence_frame": convergence_frame(u, u_star),
        "convergence_frame_1db": convergence_frame(u, u_star, tolerance=TOLERANCE_1DB),
        "commit_frame": commit,
        "regret_fraction_after_commit": regret_fraction(pf["regret"], u_star, commit),
    }
    nees = [x for x in pf.get("nees", []) if x is not None]
    out["nees_above_chi2_99"] = float(np.mean(np.array(nees) > CHI2_99_4DOF)) if nees else None
    lost = pf.get("track_lost")
    out["track_lost_frames"] = None if lost is None else int(sum(bool(x) for x in lost))
    restarts = pf.get("cc_reinitiated")
    out["cc_reinitiations"] = None if restarts is None else int(sum(bool(x) for x in restarts))
    return out


def commit_frame(commits: Sequence[bool] | None) -> int | None:
    """The first frame whose inbox held a commit notice; None if none did or unknown."""
    if commits is None:
        return None
    return next((k for k, c in enumerate(commits) if c), None)


def regret_fraction(
    regret: Sequence[float], optimal_utility: Sequence[float], start: int | None
) -> float | None:
    """Sum of regret over sum of optimal utility from frame ``start`` on (None without a
    start or an optimal utility to divide by)."""
    if start is None:
        return None
    total = float(np.sum(optimal_utility[start:]))
    return float(np.sum(regret[start:])) / total if total > 0 else None


def counted_values(inbox: Sequence[Feedback]) -> int:
    """|F_k|: the values of a frame's feedback that served channel selection."""
    return sum(msg.value_count for msg in inbox if msg.counted)


def gate_half_width_m(scenario: Scenario) -> float:
    """Half the range span (m) in which a node's matched filter finds the echo: the gate
    is placed so the predicted echo is mid-way in its ``gate - pulse`` valid samples, so a
    position error beyond this puts the echo outside some node's gate."""
    span = scenario.radar.gate_samples - scenario.pulse_samples
    return 0.5 * span * scenario.range_bin_m


def node_lost(estimate: NodeEstimate) -> bool:
    """The node's own loss flag: True when it aimed this frame's gate and beam by its search
    pattern, having lost the target (``dwell_mode == "search"``)."""
    return estimate.dwell_mode == "search"


def nees(state: TrackState, truth: FrameTruth) -> float | None:
    """The CC's normalised estimation error squared e' P^-1 e over (x, y, vx, vy) at
    mid-frame; None if the state or the covariance is not finite or not positive definite."""
    p = np.asarray(state.covariance, dtype=float).reshape(4, 4)
    e = np.concatenate(
        [
            np.asarray(state.position_m, dtype=float) - truth.target_m,
            np.asarray(state.velocity_mps, dtype=float) - truth.target_velocity_mps,
        ]
    )
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(e))):
        return None
    w, v = np.linalg.eigh(0.5 * (p + p.T))
    if w[0] <= 0.0 or w[0] <= _MIN_CONDITION * w[-1]:
        return None
    y = v.T @ e
    return float(np.sum(y * y / w))


def frame_metrics(
    scenario: Scenario,
    truth: FrameTruth,
    estimates: Sequence[NodeEstimate],
    state: TrackState,
    inbox: Sequence[Feedback],
    channels: Sequence[int],
) -> dict[str, Any]:
    """The metrics of one frame (the one function the engine and the bus recorder call).

    ``estimates`` holds one per node, in node order, with a non-detection standing in for a
    node that sent none; ``inbox`` is the frame's feedback (its counted values are |F_k|; a
    commit notice sets ``"commit"``); ``channels`` the frame's matching. ``"track_lost"``:
    the CC's position error beyond :func:`gate_half_width_m`, or a node lost its own track."""
    opt = best_matching(truth.sinr)
    u_star = utility(truth.sinr, opt)
    u = float(np.sum(truth.chosen_sinr))
    err = float(np.hypot(*(np.array(state.position_m) - truth.target_m)))

    def db(x: float) -> float:
        return float(10 * np.log10(x))

    detected = [bool(e.detected) for e in estimates]
    lost_nodes = [node_lost(e) for e in estimates]
    metrics: dict[str, Any] = {
        "utility": u,
        "optimal_utility": u_star,
        "regret": u_star - u,
        "optimal": tuple(opt),
        "feedback_values": counted_values(inbox),
        "collisions": int(np.sum(truth.collided)),
        "position_error_m": err,
        "sinr_true_db": [db(g) for g in truth.chosen_sinr],
        "sinr_est_db": [e.sinr_db if e.detected else None for e in estimates],
        "range_error_m": [
            (e.range_m - float(truth.ranges_m[e.node])) if e.detected else None for e in estimates
        ],
        "detected": detected,
        "detecting_nodes": sum(detected),
        "nodes_lost": lost_nodes,
        "nees": nees(state, truth),
    }
    metrics["track_lost"] = bool(err > gate_half_width_m(scenario) or any(lost_nodes))
    metrics["cc_reinitiated"] = bool(state.reinitiated)
    metrics["commit"] = any(msg.kind == COMMIT_KIND for msg in inbox)
    metrics["channels"] = list(channels)
    return metrics
