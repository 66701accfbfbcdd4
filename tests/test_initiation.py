"""The CC's track re-initiation (crn_hil.tracking.initiation): a fix from one node's range
and monopulse angle, the loss rule, the tentative restart and its confirmation."""

import math

import numpy as np
import pytest

from crn_hil.messages import NodeEstimate
from crn_hil.tracking.initiation import (
    CONFIRM_FRAMES,
    MAX_FIX_SIN_SIGMA,
    REJECTED_FRAMES,
    TrackInitiation,
    single_node_fix,
)
from crn_hil.tracking.tracker import Tracker, stacked_measurement

NODES = np.array([[0.0, 0.0], [6000.0, 0.0]])
FRAME_S = 0.05
VELOCITY = np.array([150.0, 100.0])
START = np.array([3000.0, 4000.0])


def _truth(frame: int) -> np.ndarray:
    return np.concatenate([START + VELOCITY * (frame + 0.5) * FRAME_S, VELOCITY])


def _estimate(frame: int, node: int, offset_m=(0.0, 0.0), sigma_u=2e-3) -> NodeEstimate:
    """Node ``node``'s exact measurement of the target at ``frame``, its beam on the target
    (a target shifted by ``offset_m`` stands for a detection of something else)."""
    x = _truth(frame) + np.concatenate([offset_m, [0.0, 0.0]])
    d = x[:2] - NODES[node]
    pointing = math.atan2(d[1], d[0]) + 0.01
    hx, _ = stacked_measurement(x, NODES[[node]], np.array([pointing]))
    return NodeEstimate(
        frame=frame, node=node, channel=node, detected=True, collided=False,
        range_m=float(hx[0]), radial_velocity_mps=float(hx[1]), sin_angle=float(hx[2]),
        sinr_db=10.0, post_sinr_db=30.0, range_sigma_m=0.5, velocity_sigma_mps=0.5,
        sin_angle_sigma=sigma_u, noise_power_w=1e-12, sensed_power_w=(1e-12, 1e-12),
        pointing_rad=pointing,
    )  # fmt: skip


def _lost_tracker() -> Tracker:
    """A CC track 600 m off the target, confident (1 m), at mid-frame 0."""
    prior = _truth(0) + np.array([600.0, 0.0, 0.0, 0.0])
    t = Tracker(NODES, prior, np.array([1.0, 1.0, 0.5, 0.5]), FRAME_S, 0.5)
    t.predict()
    return t


def test_single_node_fix_places_the_target_with_an_honest_covariance():
    e = _estimate(0, 0)
    fix = single_node_fix(e, NODES[0], max_speed_mps=250.0)
    assert fix is not None and fix.node == 0
    assert np.allclose(fix.state[:2], _truth(0)[:2], atol=1e-6)
    los = (_truth(0)[:2] - NODES[0]) / e.range_m
    across = np.array([-los[1], los[0]])
    cov = fix.covariance
    assert los @ cov[:2, :2] @ los == pytest.approx(0.25)
    cross = e.range_m * 2e-3 / math.sqrt(1 - e.sin_angle**2)
    assert across @ cov[:2, :2] @ across == pytest.approx(cross**2)
    assert across @ cov[2:, 2:] @ across == pytest.approx(250.0**2)
    assert los @ fix.state[2:] == pytest.approx(VELOCITY @ los)
    err = _truth(0) - fix.state  # the unknown cross-range velocity: within the sigma
    assert err @ np.linalg.solve(cov, err) < 9.0


def test_an_ambiguous_angle_gives_no_fix():
    e = _estimate(0, 0, sigma_u=2 * MAX_FIX_SIN_SIGMA)
    assert single_node_fix(e, NODES[0], max_speed_mps=250.0) is None


def _run(watcher: TrackInitiation, frames, make) -> list[bool]:
    """Frames of the CC's loop: update, watch, predict; ``make(k)`` gives the estimates."""
    out = []
    for k in frames:
        est = make(k)
        fused = watcher.tracker.update(est)
        out.append(watcher.watch(est, fused))
        watcher.tracker.predict()
    return out


def test_a_lost_track_restarts_on_confirmed_detections():
    """Node 0 detects the target every frame; the track, 600 m off, rejects it: after
    ``REJECTED_FRAMES`` loss frames a tentative track starts at node 0's fix, the next
    detection confirms it, and the CC's track then follows the target again."""
    t = _lost_tracker()
    w = TrackInitiation(t)
    restarted = _run(w, range(REJECTED_FRAMES + 1), lambda k: [_estimate(k, 0)])
    assert restarted == [False] * REJECTED_FRAMES + [True]
    assert w.count == 1
    _run(w, range(REJECTED_FRAMES + 1, 40), lambda k: [_estimate(k, 0), _estimate(k, 1)])
    assert w.count == 1
    assert np.hypot(*(t.state[:2] - _truth(40)[:2])) < 1.0  # predicted to mid-frame 40


def test_two_nodes_agreeing_in_one_frame_restart_at_once():
    t = _lost_tracker()
    w = TrackInitiation(t)
    make = lambda k: [_estimate(k, 0), _estimate(k, 1)]  # noqa: E731
    assert _run(w, range(REJECTED_FRAMES), make) == [False] * (REJECTED_FRAMES - 1) + [True]


def test_frames_without_detections_do_not_count_and_a_fused_frame_resets():
    t = _lost_tracker()
    w = TrackInitiation(t)
    _run(w, range(REJECTED_FRAMES - 1), lambda k: [_estimate(k, 0)])
    _run(w, range(REJECTED_FRAMES - 1, 10), lambda k: [])
    assert w.rejected == REJECTED_FRAMES - 1 and w.count == 0
    w.watch([_estimate(10, 0)], fused=1)
    assert w.rejected == 0


def test_an_unconfirmed_tentative_track_is_dropped():
    """Detections of something 200 m from the target in each frame start tentative tracks
    that the target's later detections never confirm (the false one stops coming)."""
    t = _lost_tracker()
    w = TrackInitiation(t)
    _run(w, range(REJECTED_FRAMES), lambda k: [_estimate(k, 0, offset_m=(0.0, 200.0))])
    assert w.tentative is not None and w.count == 0
    far = lambda k: [_estimate(k, 1, offset_m=(-400.0, 0.0))]  # noqa: E731
    _run(w, range(REJECTED_FRAMES, REJECTED_FRAMES + CONFIRM_FRAMES), far)
    assert w.count == 0
    # the first tentative track (frame REJECTED_FRAMES - 1) timed out after CONFIRM_FRAMES
    # and the far detection of that frame started the one now waiting
    assert w.tentative is not None
    assert w.tentative_frame == REJECTED_FRAMES + CONFIRM_FRAMES - 1
