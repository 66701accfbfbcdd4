"""Events of a run: what a user looks for on a timeline, derived after the fact per frame.

``frame_events(before, frame, ...)`` is one pure step: from what frame k holds already
(the IQ blocks, the estimates the CC fused, the feedback, the truth, the metrics and, over
the bus, the nodes the CC dropped in it) and the ``EventState`` after frame k - 1, it gives
frame k's events, each node's state for Foxglove's State Transitions panel, and the state
after frame k. No actor sees any of it; the frame writer writes the events as
``foxglove.Log`` messages (``/viz/events``) and the node states in the plot scalars, so the
in-process and the distributed recording agree by construction.

The events, in the order a frame lists them:
* **commit** (once): the frame whose metrics say ``commit`` (its inbox held the CC's commit
  notice); the text names the matching of the frame's ``etc-list`` of one matching;
* **track lost / re-acquired**: the metrics' ``track_lost`` (the CC's error beyond the
  range gate, or a node lost its own track), with the error and the nodes lost;
* **node lost / acquired / re-acquired the target**: a node's own track, from the counts
  its estimates carry (``track_losses``, ``acquisitions``: the node's own bookkeeping),
  each time one grows;
* **dropped** / **timed out** / **back**: a node the CC dropped for the rest of the run
  (``dropped``: the bus's bookkeeping, with why), and a node whose IQ block is in the frame
  but whose estimate the CC did not fuse, and the frame it is fused again;
* **collision**: per channel that two nodes or more used (the truth), naming the nodes
  and which of them flagged it from their own signal; a flag that truth does not confirm
  is an event of its own;
* **missed detection**: a fused estimate without a detection: the first of a node's run of
  misses at WARNING, the ones after it at DEBUG (shown once the Log panel's minimum level is
  lowered), and the detection that ends the run at INFO, with its length.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from crn_hil.io.log.run_info import DROP_REASONS
from crn_hil.messages import Feedback, IQBlock, NodeEstimate
from crn_hil.policies.etc_exploration import LIST_KIND
from crn_hil.rf.emulator import FrameTruth

#: foxglove.Log levels (the numbers of its LogLevel enum)
DEBUG, INFO, WARNING, ERROR = 1, 2, 3, 4
#: what each node's State Transitions series shows, per frame
NODE_STATES = ("detected", "missed", "collided", "timed out", "dropped")


@dataclass(frozen=True)
class Event:
    """One log line: ``level`` (INFO/WARNING/ERROR), who it is about (``cc``, ``node/3``,
    ``channel/5``) and what happened."""

    level: int
    name: str
    message: str


@dataclass(frozen=True)
class EventState:
    """What the events of the next frame depend on: the commit, the nodes timed out and
    those missing the target (since which frame), the nodes dropped for the run, whether
    the fused track was lost (since when) and each node's own track: its counts of losses
    and acquisitions so far, and the frame it lost the target in (None while it tracks)."""

    committed: bool = False
    timed_out: Mapping[int, int] = field(default_factory=dict)
    dropped: frozenset[int] = frozenset()
    missing: Mapping[int, int] = field(default_factory=dict)
    track_lost_since: int | None = None
    own_track: Mapping[int, tuple[int, int, int | None]] = field(default_factory=dict)


@dataclass(frozen=True)
class FrameEvents:
    """Frame k's events, each node's state (in IQ-block order) and the state after frame k."""

    events: list[Event]
    node_state: list[str]
    after: EventState


def frame_events(
    before: EventState,
    frame: int,
    blocks: Sequence[IQBlock],
    fused: Sequence[NodeEstimate],
    feedback: Sequence[Feedback],
    truth: FrameTruth,
    metrics: Mapping[str, Any],
    dropped: Mapping[int, str] | None = None,
) -> FrameEvents:
    """The events of frame ``frame`` (see the module docstring), after ``before``;
    ``dropped``: the nodes the CC dropped in this frame and why (a key of
    ``DROP_REASONS``), none in a run in one process."""
    by_node = {e.node: e for e in fused}
    events: list[Event] = []
    committed = before.committed or _commit(frame, feedback, metrics, events)
    lost_since = _track(before.track_lost_since, frame, metrics, events)
    own = _own_tracks(before.own_track, frame, fused, events)
    drops = dict(dropped or {})
    timed_out = _timeouts(before, frame, blocks, by_node, drops, events)
    gone = before.dropped | drops.keys()
    _collisions(frame, blocks, by_node, truth, events)
    missing = _misses(before.missing, frame, fused, events)
    states = [
        _node_state(by_node.get(b.node), bool(truth.collided[b.node]), b.node in gone)
        for b in blocks
    ]
    after = EventState(committed, timed_out, frozenset(gone), missing, lost_since, own)
    return FrameEvents(events, states, after)


def _node_state(estimate: NodeEstimate | None, collided: bool, dropped: bool) -> str:
    if estimate is None:
        return "dropped" if dropped else "timed out"
    if collided:
        return "collided"
    return "detected" if estimate.detected else "missed"


def _commit(
    frame: int, feedback: Sequence[Feedback], metrics: Mapping[str, Any], out: list[Event]
) -> bool:
    """Whether the exploration commits in this frame (an event if so)."""
    if not metrics.get("commit"):
        return False
    lists = sorted((f for f in feedback if f.kind == LIST_KIND), key=lambda f: f.node)
    single = bool(lists) and all(len(f.values) == 1 for f in lists)
    matching = ", ".join(str(int(f.values[0])) for f in lists) if single else ""
    text = f"frame {frame}: commit" + (f" to the matching ({matching})" if matching else "")
    out.append(Event(INFO, "cc", text + ": the exploration ends"))
    return True


def _track(
    lost_since: int | None, frame: int, metrics: Mapping[str, Any], out: list[Event]
) -> int | None:
    """Loss and re-acquisition of the fused track (the metrics' ``track_lost``); the frame
    it was lost in, or None."""
    lost = metrics.get("track_lost")
    if lost is None or bool(lost) == (lost_since is not None):
        return lost_since
    error = f"the CC is {float(metrics['position_error_m']):.0f} m off the target"
    if lost:
        searching = [m for m, x in enumerate(metrics.get("nodes_lost", ())) if x]
        # with no node searching, the metric says the CC's error is beyond the range gate
        why = f"node {_listed(searching)} searching ({error})" if searching else error
        out.append(Event(WARNING, "cc", f"frame {frame}: track lost: {why}"))
        return frame
    text = f"frame {frame}: track re-acquired after {_frames(frame - lost_since)} lost: {error}"
    out.append(Event(INFO, "cc", text))
    return None


def _own_tracks(
    before: Mapping[int, tuple[int, int, int | None]],
    frame: int,
    fused: Sequence[NodeEstimate],
    out: list[Event],
) -> Mapping[int, tuple[int, int, int | None]]:
    """Each node's own track: an event when its count of losses grows (it searches from
    the next frame on) or its count of acquisitions does (``acquired`` if it never lost the
    target: it started searching; else ``re-acquired``, after how long)."""
    now = dict(before)
    for e in fused:
        losses, acquisitions, lost_at = now.get(e.node, (0, 0, None))
        name = f"node/{e.node}"
        if e.track_losses > losses:
            out.append(Event(WARNING, name, f"frame {frame}: lost the target (its own track)"))
            lost_at = frame
        if e.acquisitions > acquisitions:
            text = f"frame {frame}: acquired the target"
            if e.track_losses:
                # both counts grow at once only after frames without its estimate
                gap = lost_at is None or lost_at == frame
                since = "" if gap else f" after {_frames(frame - lost_at)} searching"
                text = f"frame {frame}: re-acquired the target{since}"
            out.append(Event(INFO, name, text))
            lost_at = None
        now[e.node] = (e.track_losses, e.acquisitions, lost_at)
    return now


def _timeouts(
    before: EventState,
    frame: int,
    blocks: Sequence[IQBlock],
    by_node: Mapping[int, NodeEstimate],
    dropped: Mapping[int, str],
    out: list[Event],
) -> Mapping[int, int]:
    """Nodes the CC went on without (since which frame), with an event when one starts or
    ends; a node dropped in this frame has one event, which says why, and none after it."""
    now = dict(before.timed_out)
    for m in sorted({b.node for b in blocks} | dropped.keys()):
        if m in dropped:
            text = f"frame {frame}: dropped for the rest of the run ({DROP_REASONS[dropped[m]]})"
            if m not in by_node:
                now.setdefault(m, frame)
                text += ", the CC went on without its estimate"
            out.append(Event(ERROR, f"node/{m}", text))
        elif m not in by_node and m not in now and m not in before.dropped:
            now[m] = frame
            text = f"frame {frame}: timed out, the CC went on without its estimate"
            out.append(Event(ERROR, f"node/{m}", text))
        elif m in by_node and m in now:
            text = f"frame {frame}: back after {_frames(frame - now.pop(m))} timed out"
            out.append(Event(INFO, f"node/{m}", text))
    return now


def _misses(
    before: Mapping[int, int], frame: int, fused: Sequence[NodeEstimate], out: list[Event]
) -> Mapping[int, int]:
    """Each node's run of missed detections (since which frame): its first miss, the misses
    after it and the detection that ends it."""
    now = dict(before)
    for e in fused:
        name, since = f"node/{e.node}", now.get(e.node)
        if not e.detected:
            text = f"frame {frame}: missed detection on channel {e.channel}"
            if since is None:
                now[e.node] = frame
                out.append(Event(WARNING, name, text))
            else:
                out.append(Event(DEBUG, name, f"{text} ({frame - since + 1} in a row)"))
        elif since is not None:
            del now[e.node]
            text = f"frame {frame}: detecting again after {_frames(frame - since)} of misses"
            out.append(Event(INFO, name, text))
    return now


def _collisions(
    frame: int,
    blocks: Sequence[IQBlock],
    by_node: Mapping[int, NodeEstimate],
    truth: FrameTruth,
    out: list[Event],
) -> None:
    """One event per channel shared by two nodes or more, and per unconfirmed flag."""
    shared: dict[int, list[int]] = {}
    for b in blocks:
        if truth.collided[b.node]:
            shared.setdefault(b.channel, []).append(b.node)
    for ch in sorted(shared):
        nodes = shared[ch]
        flagged = [m for m in nodes if m in by_node and by_node[m].collided]
        said = f" (flagged by node {_listed(flagged)})" if flagged else ""
        text = f"frame {frame}: collision on channel {ch}: nodes {_listed(nodes)}{said}"
        out.append(Event(WARNING, f"channel/{ch}", text))
    for b in blocks:
        e = by_node.get(b.node)
        if e is not None and e.collided and not truth.collided[b.node]:
            text = f"frame {frame}: flagged a collision, but no other node used channel {b.channel}"
            out.append(Event(INFO, f"node/{b.node}", text))


def _listed(nodes: Sequence[int]) -> str:
    return ", ".join(str(m) for m in nodes)


def _frames(n: int) -> str:
    return f"{n} frame" if n == 1 else f"{n} frames"
