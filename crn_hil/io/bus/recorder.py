"""The recorder's process loop: serve the run info, record the run, finish the file, ack.

The recorder subscribes to every recorded key of the run (each node's IQ, estimate and
feedback, the tape, truth, geometry and the CC's state), as its publishers put them, plus
``ctl/frame_done`` from the CC (which estimates it fused, in what order it sent the frame's
feedback). ``BusRecorder`` collects what the catalog says a frame holds and writes it
through the same ``FrameWriter`` as the in-process record (the same bytes), with the
metrics it computes itself and the Foxglove views (they never cross the bus).

What the bus did goes into the ``crn-hil.bus`` metadata: the frames each node is missing
from, the nodes the CC dropped (``ctl/dropped``: from which frame, why), the frames that
waited ``HELD_S`` or more for their nodes (how long, for whom) and, with real-time pacing,
every frame that missed its deadline and by how much.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from crn_hil.io.bus.protocol import (
    POLL_S,
    WRITTEN_EVERY,
    PeerLost,
    Presence,
    RunContext,
    StopCheck,
    js,
    recv,
)
from crn_hil.io.bus.transport import BusMessage, Transport
from crn_hil.io.bus.validation import Inbound
from crn_hil.io.log import catalog, codec, topics
from crn_hil.io.log.catalog import Entry, FrameMetrics
from crn_hil.io.log.frame_writer import FrameWriter, Part, Parts, Tee, every_node, messages
from crn_hil.io.log.run_info import BUS_METADATA_NAME
from crn_hil.io.log.writer import RunLogWriter
from crn_hil.run.metrics import frame_metrics

#: a frame that waits this long (s) for its nodes is listed in the metadata (``held_up``)
HELD_S = 0.5


@dataclass
class _Frame:
    got: dict[Entry, list[Part]] = field(default_factory=dict)  # in arrival order
    done: dict | None = None  # the CC's frame_done header


@dataclass
class RecorderReport:
    frames: int = 0
    messages: int = 0
    complete: bool = False
    missing: dict[int, list[int]] = field(default_factory=dict)
    late_ms: dict[int, float] = field(default_factory=dict)  # frame: ms past its deadline
    held: dict[int, tuple[float, int | None]] = field(default_factory=dict)  # frame: (s, by)
    dropped: dict[int, tuple[int, str]] = field(default_factory=dict)  # node: (frame, why)
    senders: dict[str, set[str]] = field(default_factory=dict)


_FROM_BUS = tuple(e for e in catalog.RECORDED if e.on_bus)


def data_topics(ctx: RunContext) -> list[str]:
    """The run's recorded topics that cross the bus (the views are the recorder's own)."""
    nodes = range(ctx.nodes)
    return [e.topic(m) for e in _FROM_BUS for m in (nodes if e.per_node else [None])]


def recorded_keys(ctx: RunContext) -> list[str]:
    """What the recorder subscribes to: every recorded key, frame_done, the drain, shutdown."""
    ctl = [ctx.ctl(name) for name in ("frame_done", "dropped", "eos", "shutdown")]
    return [ctx.key(topic) for topic in data_topics(ctx)] + ctl


def _last_per_node(parts: list[Part], wanted) -> list[Part] | None:
    """The last part of each wanted node, in ``wanted`` order; None if one is missing."""
    by_node = {p.msg.node: p for p in parts}
    if any(m not in by_node for m in wanted):
        return None
    return [by_node[m] for m in wanted]


def _in_sent_order(parts: list[Part], sent: list[int]) -> list[Part] | None:
    """Parts in the order the CC sent them (``sent``: addressees; per node, arrival order)."""
    by_node: dict[int, list[Part]] = {}
    for p in parts:
        by_node.setdefault(p.msg.node, []).append(p)
    out = []
    for m in sent:
        queue = by_node.get(m)
        if not queue:
            return None
        out.append(queue.pop(0))
    return out


class BusRecorder:
    """Collects each frame's messages as the catalog says a frame holds them and writes the
    frame through the ``FrameWriter`` (the same bytes as the in-process ``FrameLogger``),
    with the metrics it computes and the Foxglove views. An estimate the CC did not fuse
    (it came after the CC timed its node out) is not written."""

    def __init__(
        self,
        w: RunLogWriter,
        ctx: RunContext,
        views_on: bool = True,
        tee: Tee | None = None,
    ):
        self.ctx = ctx
        self.out = FrameWriter(w, ctx.scenario, ctx.geometry, views_on, tee)
        self.frames: dict[int, _Frame] = {}
        self.next = 0
        self.eos: int | None = None
        self.report = RecorderReport()
        self._keys = {ctx.ctl(n): n for n in ("frame_done", "dropped", "eos")}
        self._topics = {ctx.key(topic): topic for topic in data_topics(ctx)}
        self._entry = {topic: topics.spec_of(topic) for topic in data_topics(ctx)}

    def _f(self, k: int) -> _Frame:
        return self.frames.setdefault(k, _Frame())

    def on_message(self, msg: BusMessage, obj: Any) -> None:
        """One admitted message and what ``Inbound.admit`` decoded of it."""
        topic = self._topics.get(msg.key)
        if topic is not None:
            self._part(topic, obj, msg.payload, msg.sender)
            return
        name = self._keys.get(msg.key)
        if name == "eos":
            self.eos = int(obj["frames"])
        elif name == "frame_done":
            self._f(obj["frame"]).done = obj
        elif name == "dropped":
            self.report.dropped.setdefault(obj["node"], (obj["frame"], obj["reason"]))

    def _part(self, topic: str, obj: Any, p: bytes, sender: str) -> None:
        """One received message of ``topic``: ``obj`` decoded from its codec bytes ``p``."""
        self.report.senders.setdefault(topic, set()).add(sender)
        entry = self._entry[topic]
        k = 0 if entry.per == "once" else obj.frame
        if k < self.next:  # e.g. an estimate after its frame was fused and written
            return
        self._f(k).got.setdefault(entry, []).append(Part(topic, obj, p))

    def _select(self, entry: Entry, k: int, f: _Frame) -> list[Part] | None:
        """What frame k is written with of ``entry``; None while some of it is missing."""
        got = f.got.get(entry, [])
        if entry.per == "once" and k != 0:
            return []
        if entry.per in ("once", "frame"):
            return got[-1:] or None
        if entry.per == "node":
            return _last_per_node(got, range(self.ctx.nodes))
        if entry.per == "fused":  # a late estimate the CC did not fuse is not recorded
            return _last_per_node(got, f.done["fused"])
        return _in_sent_order(got, f.done["feedback"])

    def _ready(self, k: int) -> Parts | None:
        f = self.frames.get(k)
        if f is None or f.done is None:
            return None
        parts: Parts = {}
        for entry in _FROM_BUS:
            chosen = self._select(entry, k, f)
            if chosen is None:
                return None
            parts[entry] = chosen
        return parts

    def pump(self) -> None:
        while (parts := self._ready(self.next)) is not None:
            self._write(self.next, parts)
            self.next += 1

    @property
    def done(self) -> bool:
        return self.eos is not None and self.next >= self.eos

    def _write(self, k: int, parts: Parts) -> None:
        done = self.frames.pop(k).done
        blocks = messages(parts, catalog.IQ)
        full = every_node(k, messages(parts, catalog.ESTIMATE), blocks)
        (truth,) = messages(parts, catalog.TRUTH)
        (state,) = messages(parts, catalog.STATE)
        inbox = messages(parts, catalog.FEEDBACK)
        channels = [b.channel for b in blocks]
        metrics = frame_metrics(self.ctx.scenario, truth, full, state, inbox, channels)
        parts[catalog.METRICS] = [Part(topics.METRICS, FrameMetrics(k, metrics))]
        self.out.write(k, parts, {int(m): why for m, why in done["dropped"].items()})
        self._bus_record(k, done)
        self.report.frames = k + 1

    def _bus_record(self, k: int, done: dict) -> None:
        """What frame k's ``frame_done`` says about the bus: who is missing, how long the
        frame waited for its nodes, how late it ended."""
        r = self.report
        for m in done["missing"]:
            r.missing.setdefault(m, []).append(k)
        if done["late_s"] > 0:
            r.late_ms[k] = round(done["late_s"] * 1e3, 1)
        if done["held_s"] >= HELD_S:
            r.held[k] = (round(done["held_s"], 3), done["held_by"])

    def metadata(self, interrupted: str | None = None) -> dict[str, str]:
        r = self.report
        held = {str(k): {"s": s, "node": m} for k, (s, m) in sorted(r.held.items())}
        dropped = {str(m): {"frame": f, "reason": why} for m, (f, why) in sorted(r.dropped.items())}
        return {
            "frames_recorded": str(r.frames),
            "frames_expected": str(self.ctx.frames),
            "missing": _js({str(m): v for m, v in sorted(r.missing.items())}),
            "late_frames": str(len(r.late_ms)),
            "deadline_misses_ms": _js({str(k): v for k, v in sorted(r.late_ms.items())}),
            "held_up": _js(held),
            "dropped": _js(dropped),
            "senders": _js({k: sorted(v) for k, v in sorted(r.senders.items())}),
            "interrupted": interrupted or "",
        }


def _js(d) -> str:
    return js(d).decode()


def lower_priority(by: int) -> None:
    """Lower the CPU priority (raise the nice value) of every thread of this process,
    Zenoh's included, by ``by``: on Linux each thread has its own nice value, and
    ``os.nice`` changes only the caller's."""
    if by <= 0:
        return
    try:
        tids = [int(p.name) for p in Path("/proc/self/task").iterdir()]
    except OSError:
        tids = []
    if not tids:
        os.nice(by)
        return
    for tid in tids:
        try:
            os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + by)
        except OSError:  # a thread that has just ended
            continue


def run_recorder(
    t: Transport,
    w: RunLogWriter,
    ctx: RunContext,
    stop: StopCheck | None = None,
    *,
    views_on: bool = True,
    shutdown_timeout_s: float = 10.0,
    tee: Tee | None = None,
    nice: int = 0,
) -> RecorderReport:
    """Serve the run info, record the run's topics, finish the file, ack the drain.

    ``nice``: lower this process's CPU priority by that much once it has announced itself
    (``lower_priority``): the others' start-up waits for this one's, the run does not.
    ``w`` must be started. On any exit (also Ctrl-C / SIGTERM) the file is finished, so it
    holds every frame completed so far."""
    t.serve(ctx.key(topics.RUN_INFO_PATH), codec.encode(ctx.info))
    for key in recorded_keys(ctx):
        t.subscribe(key)
    presence = Presence(t, ctx, "recorder")
    inbound = Inbound(ctx, presence, "recorder")  # the sender and content check of every put
    rec = BusRecorder(w, ctx, views_on, tee)
    presence.announce()
    lower_priority(nice)
    shut_key, written_key, reported = ctx.ctl("shutdown"), ctx.ctl("written"), 0
    interrupted: str | None = "stopped before the end of the run"
    try:
        while not rec.done:
            msg = recv(t, stop)
            if msg is None:
                continue
            if msg.kind == "put":
                obj = inbound.admit(msg)
                if obj is None:  # foreign or malformed: counted, not recorded
                    continue
                if msg.key == shut_key:
                    interrupted = "the coordinator shut the run down before the end"
                    break
                rec.on_message(msg, obj)
                rec.pump()
                if rec.next >= reported + WRITTEN_EVERY:  # the CC keeps the backlog bounded
                    reported = rec.next
                    t.publish(written_key, js({"frames": reported}))
            elif presence.on(msg) == "cc" and msg.kind == "gone":
                raise PeerLost(  # names the coordinator as the process at fault
                    f"recorder: the coordinator left the run after frame {rec.next}", "cc"
                )
        else:
            interrupted = None
    finally:
        if not w.finished:
            w.add_metadata(BUS_METADATA_NAME, rec.metadata(interrupted) | inbound.metadata())
            w.finish()
    rec.report.messages = w.messages
    rec.report.complete = interrupted is None
    if interrupted is None:
        t.publish(ctx.ctl("ack"), js({"frames": rec.next, "messages": w.messages}))
        deadline = time.monotonic() + shutdown_timeout_s
        while time.monotonic() < deadline:
            msg = t.recv(POLL_S)
            if msg is not None and (
                msg.key == shut_key or (presence.on(msg) == "cc" and msg.kind == "gone")
            ):
                break
    return rec.report
