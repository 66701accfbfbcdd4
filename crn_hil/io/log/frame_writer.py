"""One frame writer: the in-process logger and the bus recorder write a frame through it.

``FrameWriter.write(k, parts)`` writes frame k's messages in the order of
``crn_hil.io.log.catalog`` (geometry at frame 0, tape, feedback, IQ, estimates, state,
truth, metrics, then the Foxglove views it derives from them: scene, range-Doppler maps,
plot scalars and the events of ``crn_hil.io.log.events``), all at the frame's log time
(Unix-epoch ns from the scenario's start time), so a recording made in one process and one
made over the bus hold the same bytes by construction. With the views it also writes the
Foxglove layout record (``crn_hil.io.log.layout``) before the first frame. ``parts`` maps
a catalog entry to its ``Part`` s: the message, and its codec bytes when they are at hand
already (the bus recorder writes what it received).

``FrameLogger`` is the engine observer that hands each ``FrameRecord`` to the writer.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

from crn_hil.io.log import catalog, codec, events, topics
from crn_hil.io.log.catalog import Entry
from crn_hil.io.log.writer import signals_deferred
from crn_hil.messages import IQBlock, NodeEstimate
from crn_hil.rf.geometry import Geometry
from crn_hil.run.engine import FrameRecord
from crn_hil.scenario import Scenario

Tee = Callable[[str, int, bytes], None]


class Part(NamedTuple):
    """One message of a frame: its topic, the message, its codec bytes if already encoded."""

    topic: str
    msg: Any
    payload: bytes | None = None


Parts = dict[Entry, list[Part]]


def missing_estimate(frame: int, node: int, channel: int) -> NodeEstimate:
    """Stand-in for a node that sent nothing (metrics/plots only; never recorded)."""
    return NodeEstimate(
        frame, node, channel, False, False, None, None, None, None, None, None, None, None,
        math.nan, (),
    )  # fmt: skip


def every_node(
    frame: int, estimates: list[NodeEstimate], blocks: list[IQBlock]
) -> list[NodeEstimate]:
    """One estimate per IQ block, in block order: a stand-in where a node's is missing."""
    by_node = {e.node: e for e in estimates}
    return [by_node.get(b.node) or missing_estimate(frame, b.node, b.channel) for b in blocks]


def messages(parts: Parts, entry: Entry) -> list[Any]:
    return [p.msg for p in parts.get(entry, ())]


class FrameWriter:
    """Writes frames to ``w`` (a ``RunLogWriter``) in catalog order, with the Foxglove views
    unless ``views_on`` is False; ``tee`` also gets every (topic, log time ns, payload)."""

    def __init__(
        self,
        w,
        scenario: Scenario,
        geometry: Geometry,
        views_on: bool = True,
        tee: Tee | None = None,
    ):
        self.w = w
        self.scenario = scenario
        self.geometry = geometry
        self.views_on = views_on
        self.tee = tee
        if views_on:  # foxglove-sdk is imported only by a writer that draws the views
            from crn_hil.io.log import layout, views

            self.views = views
            self.scalars = views.ScalarView(scenario.network.nodes)
            self.events = events.EventState()
            md = layout.layout_metadata(scenario.network.nodes)
            w.add_metadata(layout.LAYOUT_METADATA_NAME, md, sealed=False)
        self.frames = 0

    def write(self, k: int, parts: Parts, dropped: Mapping[int, str] | None = None) -> None:
        """Frame k; ``dropped``: the nodes the bus dropped in it and why (for the events)."""
        t = topics.log_time_ns(self.scenario, k)
        if self.views_on:
            parts = parts | self._views(k, t, parts, dropped)
        with signals_deferred():  # a signal waits for the whole frame (and costs one hold)
            for entry in catalog.RECORDED:
                for part in parts.get(entry, ()):
                    self._put(part, t)
        self.frames += 1

    def _put(self, part: Part, t_ns: int) -> None:
        if part.payload is None and self.tee is None:
            self.w.write_message(part.topic, t_ns, part.msg)
            return
        payload = codec.encode(part.msg) if part.payload is None else part.payload
        self.w.write(part.topic, t_ns, payload)
        if self.tee is not None:
            self.tee(part.topic, t_ns, payload)

    def _views(self, k: int, t_ns: int, parts: Parts, dropped: Mapping[int, str] | None) -> Parts:
        """The 3D scene, each node's range-Doppler map, the plot scalars and the events of
        frame k."""
        blocks = messages(parts, catalog.IQ)
        present = messages(parts, catalog.ESTIMATE)
        (state,) = messages(parts, catalog.STATE)
        (truth,) = messages(parts, catalog.TRUTH)
        (metrics,) = messages(parts, catalog.METRICS)
        s, views = self.scenario, self.views
        scene = views.scene_update(t_ns, self.geometry, truth, state, present, s.channels.count)
        images = views.range_doppler_images(t_ns, blocks, s.pulse_samples)
        feedback = messages(parts, catalog.FEEDBACK)
        got = events.frame_events(
            self.events, k, blocks, present, feedback, truth, metrics.values, dropped
        )
        self.events = got.after
        full = every_node(k, present, blocks)
        scalars = self.scalars.encode(k, full, truth, metrics.values, got.node_state)
        return {
            catalog.SCENE: [Part(topics.SCENE, None, scene)],
            catalog.RANGE_DOPPLER: [
                Part(topics.range_doppler(b.node), None, image)
                for b, image in zip(blocks, images, strict=True)
            ],
            catalog.SCALARS: [Part(topics.SCALARS, None, scalars)],
            catalog.EVENTS: [
                Part(topics.EVENTS, None, log) for log in views.log_messages(t_ns, got.events)
            ],
        }


class FrameLogger:
    """Engine observer: writes every message of a FrameRecord, plus the Foxglove views."""

    def __init__(self, writer, scenario: Scenario, geometry: Geometry, views_on: bool = True):
        self.out = FrameWriter(writer, scenario, geometry, views_on)
        self._entries = [e for e in catalog.RECORDED if e.in_process is not None]

    @property
    def frames(self) -> int:
        return self.out.frames

    def on_frame(self, rec: FrameRecord) -> None:
        geometry = self.out.geometry
        parts = {
            e: [Part(e.topic_of(m), m) for m in e.in_process(rec, geometry)] for e in self._entries
        }
        self.out.write(rec.frame, parts)
