"""The events derived from each frame (crn_hil.io.log.events): one pure step per frame."""

from __future__ import annotations

import dataclasses

import numpy as np

from crn_hil.io.log.events import DEBUG, ERROR, INFO, WARNING, EventState, frame_events
from crn_hil.io.log.frame_writer import missing_estimate
from crn_hil.messages import Feedback, IQBlock
from crn_hil.rf.emulator import FrameTruth

EMPTY = np.zeros((0,), dtype=np.int16)


def _frame(k, channels, detected=None, collided=None, flagged=None, fused=None):
    """Frame k's blocks, fused estimates and truth: node m on ``channels[m]``."""
    m = range(len(channels))
    detected = detected or [True] * len(channels)
    blocks = [IQBlock(k, i, channels[i], 0, 0.0, EMPTY, 1.0, EMPTY, 1.0) for i in m]
    ests = [
        dataclasses.replace(
            missing_estimate(k, i, channels[i]),
            detected=detected[i],
            collided=bool(flagged and i in flagged),
        )
        for i in m
        if fused is None or i in fused
    ]
    hit = np.array([bool(collided and i in collided) for i in m])
    z = np.zeros(len(channels))
    truth = FrameTruth(k, np.zeros(2), np.zeros(2), z, np.ones((len(channels), 4)), z, hit, z)
    return blocks, ests, truth


def _run(frames, feedback=None, metrics=None):
    """The events of every frame, in order: (frame, level, name, message)."""
    state, out, states = EventState(), [], []
    for k, (blocks, ests, truth) in enumerate(frames):
        fb = (feedback or {}).get(k, [])
        got = frame_events(state, k, blocks, ests, fb, truth, (metrics or {}).get(k, {}))
        out += [(k, e.level, e.name, e.message) for e in got.events]
        states.append(got.node_state)
        state = got.after
    return out, states


def test_a_quiet_frame_has_no_events_and_every_node_detected():
    events, states = _run([_frame(0, [0, 1, 2])])
    assert events == [] and states == [["detected"] * 3]


def test_the_commit_is_the_frame_of_the_commit_notice_and_names_the_matching_once():
    lists = {
        3: [Feedback(3, m, "etc-list", (float(m), float(m + 1))) for m in range(2)],
        6: [Feedback(6, m, "etc-list", (float(c),)) for m, c in enumerate((4, 2))],
        7: [Feedback(7, m, "channel-metric", (1.0, 2.0)) for m in range(2)],
        9: [Feedback(9, m, "etc-list", (float(m),)) for m in range(2)],
    }
    flags = {k: {"commit": k in (6, 9)} for k in range(10)}  # a second notice is no event
    events, _ = _run([_frame(k, [0, 1]) for k in range(10)], feedback=lists, metrics=flags)
    commit = "frame 6: commit to the matching (4, 2): the exploration ends"
    assert events == [(6, INFO, "cc", commit)]
    unflagged, _ = _run([_frame(k, [0, 1]) for k in range(10)], feedback=lists)
    assert unflagged == []  # a list of one matching alone is not the commit: the notice is


def test_a_commit_without_a_list_in_its_frame_names_no_matching():
    frames = [_frame(k, [0, 1]) for k in range(5)]
    events, _ = _run(frames, metrics={k: {"commit": k == 2} for k in range(5)})
    assert events == [(2, INFO, "cc", "frame 2: commit: the exploration ends")]


def test_a_run_of_misses_warns_once_then_debugs_then_ends_with_its_length():
    d = [[True, False], [True, False], [True, False], [True, True]]
    events, states = _run([_frame(k, [0, 1], detected=d[k]) for k in range(4)])
    assert events == [
        (0, WARNING, "node/1", "frame 0: missed detection on channel 1"),
        (1, DEBUG, "node/1", "frame 1: missed detection on channel 1 (2 in a row)"),
        (2, DEBUG, "node/1", "frame 2: missed detection on channel 1 (3 in a row)"),
        (3, INFO, "node/1", "frame 3: detecting again after 3 frames of misses"),
    ]
    assert [s[1] for s in states] == ["missed", "missed", "missed", "detected"]


def test_collisions_name_the_channel_the_nodes_and_who_flagged_it():
    frame = _frame(0, [2, 2, 5, 1], collided=[0, 1], flagged=[1, 3])
    events, states = _run([frame])
    both = "frame 0: collision on channel 2: nodes 0, 1 (flagged by node 1)"
    assert events == [
        (0, WARNING, "channel/2", both),
        (0, INFO, "node/3", "frame 0: flagged a collision, but no other node used channel 1"),
    ]
    assert states == [["collided", "collided", "detected", "detected"]]


def test_a_node_the_cc_went_on_without_times_out_once_and_comes_back():
    fused = [[0, 1, 2], [0, 2], [0, 2], [0, 1, 2]]
    events, states = _run([_frame(k, [0, 1, 2], fused=fused[k]) for k in range(4)])
    assert events == [
        (1, ERROR, "node/1", "frame 1: timed out, the CC went on without its estimate"),
        (3, INFO, "node/1", "frame 3: back after 2 frames timed out"),
    ]
    assert [s[1] for s in states] == ["detected", "timed out", "timed out", "detected"]


def test_a_node_the_bus_dropped_is_one_event_that_says_why_and_dropped_after_it():
    fused = [[0, 1, 2], [0, 2], [0, 2], [0], [0]]
    drops = {1: {1: "gone"}, 3: {2: "silent"}}
    state, events, states = EventState(), [], []
    for k in range(5):
        blocks, ests, truth = _frame(k, [0, 1, 2], fused=fused[k])
        got = frame_events(state, k, blocks, ests, [], truth, {}, drops.get(k))
        events += [(k, e.level, e.name, e.message) for e in got.events]
        states.append(got.node_state)
        state = got.after
    went_on = ", the CC went on without its estimate"
    assert events == [
        (1, ERROR, "node/1", "frame 1: dropped for the rest of the run (its liveliness token "
                             "went)" + went_on),
        (3, ERROR, "node/2", "frame 3: dropped for the rest of the run (silent past the frame "
                             "timeout)" + went_on),
    ]  # fmt: skip
    assert [s[1:] for s in states] == [
        ["detected", "detected"],
        ["dropped", "detected"],
        ["dropped", "detected"],
        ["dropped", "dropped"],
        ["dropped", "dropped"],
    ]
    assert state.dropped == {1, 2} and state.timed_out == {1: 1, 2: 3}


def test_a_node_dropped_after_its_estimate_was_fused_is_not_timed_out_later():
    fused, state, events = [[0, 1], [0]], EventState(), []
    for k in range(2):
        blocks, ests, truth = _frame(k, [0, 1], fused=fused[k])
        got = frame_events(state, k, blocks, ests, [], truth, {}, {1: "gone"} if k == 0 else {})
        events += [(k, e.message) for e in got.events]
        state = got.after
    assert events == [(0, "frame 0: dropped for the rest of the run (its liveliness token went)")]
    assert got.node_state == ["detected", "dropped"]


def test_track_loss_and_re_acquisition_from_the_metrics():
    lost = {
        k: {"track_lost": k in (2, 3), "position_error_m": 10.0 * k, "nodes_lost": [k == 3]}
        for k in range(5)
    }
    events, _ = _run([_frame(k, [0]) for k in range(5)], metrics=lost)
    assert events == [
        (2, WARNING, "cc", "frame 2: track lost: the CC is 20 m off the target"),
        (4, INFO, "cc", "frame 4: track re-acquired after 2 frames lost: the CC is 40 m off "
                        "the target"),
    ]  # fmt: skip
    by_node = {k: dict(lost[k], nodes_lost=[False, k >= 1]) for k in range(5)}
    events, _ = _run([_frame(k, [0, 1]) for k in range(3)], metrics=by_node)
    assert events[0] == (2, WARNING, "cc", "frame 2: track lost: node 1 searching (the CC is "
                                           "20 m off the target)")  # fmt: skip


def test_a_nodes_own_track_from_its_counts_of_losses_and_acquisitions():
    # (dwell mode, losses, acquisitions) per frame, as a node's own track reports them: it
    # starts searching, acquires in frame 2, loses in 4, re-acquires in 7, loses in 9
    own = [("search", 0, 0), ("search", 0, 0), ("search", 0, 1), ("track", 0, 1),
           ("track", 1, 1), ("search", 1, 1), ("cue", 1, 1), ("search", 1, 2),
           ("track", 1, 2), ("track", 2, 2)]  # fmt: skip
    frames = []
    for k, (mode, losses, acquisitions) in enumerate(own):
        blocks, (est,), truth = _frame(k, [0])
        est = dataclasses.replace(
            est, dwell_mode=mode, track_losses=losses, acquisitions=acquisitions
        )
        frames.append((blocks, [est], truth))
    events, _ = _run(frames)
    assert events == [
        (2, INFO, "node/0", "frame 2: acquired the target"),
        (4, WARNING, "node/0", "frame 4: lost the target (its own track)"),
        (7, INFO, "node/0", "frame 7: re-acquired the target after 3 frames searching"),
        (9, WARNING, "node/0", "frame 9: lost the target (its own track)"),
    ]
    # without the estimates of frames 2-7 the counts catch up at once (step k: frame k + 6)
    events, _ = _run([frames[k] for k in (0, 1, 8, 9)])
    assert [(k, level, text.split(": ", 1)[1]) for k, level, _, text in events] == [
        (2, WARNING, "lost the target (its own track)"),
        (2, INFO, "re-acquired the target"),
        (3, WARNING, "lost the target (its own track)"),
    ]


def test_the_step_is_pure_same_inputs_same_events():
    frames = [_frame(k, [k % 3, 1, 2], detected=[k % 2 == 0, True, True]) for k in range(6)]
    assert _run(frames) == _run(frames)
    state = EventState()
    blocks, ests, truth = frames[1]
    first = frame_events(state, 1, blocks, ests, [], truth, {})
    assert frame_events(state, 1, blocks, ests, [], truth, {}) == first and state == EventState()
