"""The catalog: one entry per message type a run records or puts on the bus.

An ``Entry`` holds everything the log and the bus need to agree on: the MCAP topic
(``/node/{m}/iq``; its Zenoh key is ``crn/<run_id>/node/<m>/iq``), the schema name, the
message class and its codec (``crn_hil.proto`` via ``wire``), what the channel holds
(kind, rate, description), whether it crosses the bus, what a frame of it holds (``per``)
and where the in-process engine's ``FrameRecord`` has it. ``codec``, ``topics``, the frame
writer and the bus recorder are all derived from ``CATALOG``, and the frame writer writes
a frame's messages in its order.

Adding a recorded topic: its message in ``crn_hil.proto`` (regenerate ``crn_hil_pb2``),
one entry here, and its producer.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from crn_hil.io.log import crn_hil_pb2 as pb
from crn_hil.io.log.run_info import (
    RUN_INFO_JSONSCHEMA,
    RunInfo,
    run_info_from_dict,
    run_info_to_dict,
)
from crn_hil.io.log.wire import (
    JsonCodec,
    ProtoCodec,
    ViewCodec,
    ci16_array,
    ci16_bytes,
    compact_json,
    flat,
    floats,
    plain,
)
from crn_hil.messages import Feedback, IQBlock, NodeEstimate, TrackState
from crn_hil.rf.emulator import FrameTruth
from crn_hil.rf.geometry import Geometry
from crn_hil.rf.interference import TapeFrame

if TYPE_CHECKING:
    from crn_hil.run.engine import FrameRecord

# what one frame holds of a topic (the bus recorder waits for exactly this):
# once: frame 0 only; frame: one; node: one per node; fused: one per node whose estimate
# the CC fused (ctl/frame_done "fused", in that order); sent: the CC's feedback of the
# frame (ctl/frame_done "feedback", in that order); derived: 0+, made by the frame writer
PER = ("once", "frame", "node", "fused", "sent", "derived")


@dataclass(frozen=True)
class FrameMetrics:
    """Per-frame metrics (computed against truth, after the fact): the engine's metrics dict."""

    frame: int
    values: dict[str, Any]


@dataclass(frozen=True, eq=False)
class Entry:
    """One message type: its topic, schema, codec and place in a frame."""

    pattern: str | None  # MCAP topic, ``{m}`` = node; None: not a topic (run metadata)
    schema: str
    cls: type | None  # the message class (None: a view built as bytes)
    codec: Any  # wire.ProtoCodec | wire.JsonCodec | wire.ViewCodec
    kind: str  # measurement | control | tape | truth | metrics | view | meta
    rate: str
    holds: str
    on_bus: bool = True
    per: str = "frame"
    in_process: Callable[[FrameRecord, Geometry], Sequence[Any]] | None = None

    def __post_init__(self) -> None:
        if self.per not in PER:
            raise ValueError(f"{self.schema}: per={self.per!r}, use one of {PER}")

    @property
    def per_node(self) -> bool:
        return self.pattern is not None and "{m}" in self.pattern

    def topic(self, node: int | None = None) -> str:
        """The concrete topic (``node`` for a per-node pattern)."""
        assert self.pattern is not None
        return self.pattern.format(m=node) if self.per_node else self.pattern

    def topic_of(self, msg: Any) -> str:
        return self.topic(msg.node if self.per_node else None)


# -- converters of the messages that carry arrays --------------------------------------------
def _iq_to_pb(m: IQBlock) -> pb.IQBlock:
    return pb.IQBlock(
        frame=m.frame,
        node=m.node,
        channel=m.channel,
        gate_start=m.gate_start,
        pointing_rad=m.pointing_rad,
        cube_shape=m.cube.shape,
        cube=ci16_bytes(m.cube),
        cube_scale=m.cube_scale,
        listen_shape=m.listen.shape,
        listen=ci16_bytes(m.listen),
        listen_scale=m.listen_scale,
    )


def _iq_from_pb(p: pb.IQBlock) -> IQBlock:
    return IQBlock(
        frame=p.frame,
        node=p.node,
        channel=p.channel,
        gate_start=p.gate_start,
        pointing_rad=p.pointing_rad,
        cube=ci16_array(p.cube, p.cube_shape),
        cube_scale=p.cube_scale,
        listen=ci16_array(p.listen, p.listen_shape),
        listen_scale=p.listen_scale,
    )


def _tape_to_pb(m: TapeFrame) -> pb.TapeFrame:
    return pb.TapeFrame(
        frame=m.frame,
        iq_shape=m.iq.shape,
        iq=ci16_bytes(m.iq),
        scale=flat(m.scale),
        level_w=flat(m.level_w),
        node_gain_shape=m.node_gain.shape,
        node_gain=flat(m.node_gain),
    )


def _tape_from_pb(p: pb.TapeFrame) -> TapeFrame:
    return TapeFrame(
        frame=p.frame,
        iq=ci16_array(p.iq, p.iq_shape),
        scale=floats(p.scale),
        level_w=floats(p.level_w),
        node_gain=floats(p.node_gain).reshape(tuple(p.node_gain_shape)),
    )


def _geometry_to_pb(m: Geometry) -> pb.Geometry:
    return pb.Geometry(
        nodes_m=flat(m.nodes_m),
        boresight_rad=flat(m.boresight_rad),
        target_start_m=flat(m.target_start_m),
        target_velocity_mps=flat(m.target_velocity_mps),
        motion=m.motion,
        waypoints_m=flat(m.waypoints_m),
        turn_accel_mps2=m.turn_accel_mps2,
        loop=m.loop,
    )


def _geometry_from_pb(p: pb.Geometry) -> Geometry:
    return Geometry(
        nodes_m=floats(p.nodes_m).reshape(-1, 2),
        boresight_rad=floats(p.boresight_rad),
        target_start_m=floats(p.target_start_m),
        target_velocity_mps=floats(p.target_velocity_mps),
        motion=p.motion or "constant-velocity",  # a file written before the field existed
        waypoints_m=floats(p.waypoints_m).reshape(-1, 2),
        turn_accel_mps2=p.turn_accel_mps2,
        loop=p.loop,
    )


def _truth_to_pb(m: FrameTruth) -> pb.FrameTruth:
    return pb.FrameTruth(
        frame=m.frame,
        target_m=flat(m.target_m),
        target_velocity_mps=flat(m.target_velocity_mps),
        ranges_m=flat(m.ranges_m),
        sinr_shape=m.sinr.shape,
        sinr=flat(m.sinr),
        chosen_sinr=flat(m.chosen_sinr),
        collided=flat(m.collided),
        beam_gain=flat(m.beam_gain),
    )


def _truth_from_pb(p: pb.FrameTruth) -> FrameTruth:
    return FrameTruth(
        frame=p.frame,
        target_m=floats(p.target_m),
        target_velocity_mps=floats(p.target_velocity_mps),
        ranges_m=floats(p.ranges_m),
        sinr=floats(p.sinr).reshape(tuple(p.sinr_shape)),
        chosen_sinr=floats(p.chosen_sinr),
        collided=np.array(p.collided[:], dtype=bool),
        beam_gain=floats(p.beam_gain),
    )


# metrics: known keys get typed fields (plottable); any other key goes to extra_json
_METRIC_SCALARS = (
    "utility",
    "optimal_utility",
    "regret",
    "feedback_values",
    "collisions",
    "position_error_m",
)
_METRIC_LISTS = (  # (key, container, None-able: None <-> NaN)
    ("optimal", tuple, False),
    ("channels", list, False),
    ("sinr_true_db", list, False),
    ("sinr_est_db", list, True),
    ("range_error_m", list, True),
)
# diagnostics: written when the metrics hold them, read back when the message does
_METRIC_OPTIONAL = ("detecting_nodes", "nees", "track_lost", "commit")  # nees: None <-> NaN
_METRIC_OPTIONAL_LISTS = ("detected", "nodes_lost")  # one per node, never empty
_METRIC_KEYS = (
    set(_METRIC_SCALARS)
    | {k for k, *_ in _METRIC_LISTS}
    | set(_METRIC_OPTIONAL)
    | set(_METRIC_OPTIONAL_LISTS)
)


def _metrics_to_pb(m: FrameMetrics) -> pb.FrameMetrics:
    vals = m.values
    p = pb.FrameMetrics(frame=m.frame, **{k: vals[k] for k in _METRIC_SCALARS})
    for k, _, nullable in _METRIC_LISTS:
        items = vals[k]
        getattr(p, k).extend([math.nan if v is None else v for v in items] if nullable else items)
    for k in _METRIC_OPTIONAL:
        if k in vals:
            setattr(p, k, math.nan if vals[k] is None else vals[k])
    for k in _METRIC_OPTIONAL_LISTS:
        if k in vals:
            getattr(p, k).extend(vals[k])
    extra = {k: x for k, x in vals.items() if k not in _METRIC_KEYS}
    if extra:
        p.extra_json = compact_json(extra).decode()
    return p


def _metrics_from_pb(p: pb.FrameMetrics) -> FrameMetrics:
    vals: dict[str, Any] = {k: getattr(p, k) for k in _METRIC_SCALARS}
    for k, container, nullable in _METRIC_LISTS:
        items = getattr(p, k)
        vals[k] = container([None if math.isnan(x) else x for x in items] if nullable else items)
    for k in _METRIC_OPTIONAL:
        if p.HasField(k):
            x = getattr(p, k)
            vals[k] = None if isinstance(x, float) and math.isnan(x) else x
    for k in _METRIC_OPTIONAL_LISTS:
        if getattr(p, k):
            vals[k] = list(getattr(p, k))
    if p.extra_json:
        extra = json.loads(p.extra_json)
        if not isinstance(extra, dict):
            raise ValueError("extra_json is not a JSON object")
        vals.update(extra)
    return FrameMetrics(frame=p.frame, values=vals)


PLOT_SCALARS_JSONSCHEMA = {
    "title": "crn_hil.PlotScalars",
    "type": "object",
    "properties": {
        "frame": {"type": "integer"},
        "channel": {"type": "array", "items": {"type": "integer"}},
        "sinr_est_db": {"type": "array", "items": {"type": ["number", "null"]}},
        "sinr_true_db": {"type": "array", "items": {"type": "number"}},
        "detected": {"type": "array", "items": {"type": "boolean"}},
        "collided": {"type": "array", "items": {"type": "boolean"}},
        "node_state": {"type": "array", "items": {"type": "string"}},
        "dwell_mode": {"type": "array", "items": {"type": ["string", "null"]}},
        "feedback_values": {"type": "integer"},
        "feedback_avg": {"type": "number"},
        "regret": {"type": "number"},
        "cumulative_regret": {"type": "number"},
        "position_error_m": {"type": "number"},
    },
    "required": ["frame", "channel", "sinr_est_db", "regret", "position_error_m"],
}


# -- the table, in the order the frame writer writes a frame ---------------------------------
GEOMETRY = Entry(
    "/truth/geometry", "crn_hil.Geometry", Geometry,
    ProtoCodec(pb.Geometry, _geometry_to_pb, _geometry_from_pb),
    "truth", "once (frame 0)", "TRUTH: node positions, boresights, target start and velocity",
    per="once", in_process=lambda rec, geometry: [geometry] if rec.frame == 0 else [],
)  # fmt: skip
TAPE = Entry(
    "/env/tape", "crn_hil.TapeFrame", TapeFrame,
    ProtoCodec(pb.TapeFrame, _tape_to_pb, _tape_from_pb),
    "tape", "1 per frame",
    "interference tape: every channel's interference IQ (ci16), levels, per-node gains",
    in_process=lambda rec, _: [rec.emulated.tape],
)  # fmt: skip
FEEDBACK = Entry(
    "/cc/feedback/{m}", "crn_hil.Feedback", Feedback, plain(Feedback, pb.Feedback),
    "control", "as sent (0+ per node per frame)",
    "CC -> node m feedback used in that frame's selection, with its value count",
    per="sent", in_process=lambda rec, _: rec.inbox,
)  # fmt: skip
IQ = Entry(
    "/node/{m}/iq", "crn_hil.IQBlock", IQBlock, ProtoCodec(pb.IQBlock, _iq_to_pb, _iq_from_pb),
    "measurement", "1 per node per frame",
    "node m's received IQ on its chosen channel, gate and beam (ci16 cube + "
    "passive-listening snippets)",
    per="node", in_process=lambda rec, _: rec.emulated.blocks,
)  # fmt: skip
ESTIMATE = Entry(
    "/node/{m}/estimate", "crn_hil.NodeEstimate", NodeEstimate,
    plain(NodeEstimate, pb.NodeEstimate), "measurement", "1 per node per frame",
    "node m's estimate: range, radial velocity, sin(angle), SINR, detection, collision, "
    "sensed power per channel; its gate and beam; its own track's dwell mode and losses",
    per="fused", in_process=lambda rec, _: rec.estimates,
)  # fmt: skip
STATE = Entry(
    "/cc/state", "crn_hil.TrackState", TrackState, plain(TrackState, pb.TrackState),
    "measurement", "1 per frame",
    "fused CC track state (position, velocity, 4x4 covariance) and detections fused",
    in_process=lambda rec, _: [rec.state],
)  # fmt: skip
TRUTH = Entry(
    "/truth/frame", "crn_hil.FrameTruth", FrameTruth,
    ProtoCodec(pb.FrameTruth, _truth_to_pb, _truth_from_pb), "truth", "1 per frame",
    "TRUTH: target position, ranges, true SINR matrix, chosen SINR, collisions, beam gains",
    in_process=lambda rec, _: [rec.emulated.truth],
)  # fmt: skip
METRICS = Entry(
    "/truth/metrics", "crn_hil.FrameMetrics", FrameMetrics,
    ProtoCodec(pb.FrameMetrics, _metrics_to_pb, _metrics_from_pb), "metrics", "1 per frame",
    "METRICS (vs truth): utility, regret, feedback values, position error, ...",
    on_bus=False, in_process=lambda rec, _: [FrameMetrics(rec.frame, rec.metrics)],
)  # fmt: skip
SCENE = Entry(
    "/viz/scene", "foxglove.SceneUpdate", None, ViewCodec("foxglove.SceneUpdate"),
    "view", "1 per frame",
    "3D view: nodes, target truth, CC track, node->track lines coloured by channel",
    on_bus=False,
)  # fmt: skip
RANGE_DOPPLER = Entry(
    "/viz/node/{m}/range_doppler", "foxglove.RawImage", None, ViewCodec("foxglove.RawImage"),
    "view", "1 per node per frame",
    "range-Doppler map (dB, normalised 0..1) computed from node m's IQ",
    on_bus=False, per="node",
)  # fmt: skip
SCALARS = Entry(
    "/viz/scalars", "crn_hil.PlotScalars", None,
    JsonCodec("crn_hil.PlotScalars", PLOT_SCALARS_JSONSCHEMA, dict, dict), "view", "1 per frame",
    "plot scalars: SINR (est/true), channel and state per node, F_a, regret, position error",
    on_bus=False,
)  # fmt: skip
EVENTS = Entry(
    "/viz/events", "foxglove.Log", None, ViewCodec("foxglove.Log"), "view", "0+ per frame",
    "events (Log panel): commit, collisions, missed detections, timed-out nodes, track loss",
    on_bus=False, per="derived",
)  # fmt: skip
RUN_INFO = Entry(
    None, "crn_hil.RunInfo", RunInfo,
    JsonCodec("crn_hil.RunInfo", RUN_INFO_JSONSCHEMA, run_info_to_dict, run_info_from_dict),
    "meta", "once (on the bus; in the file the metadata record crn-hil.run)",
    "run metadata: scenario, seed, trial, policy, parameters, version",
)  # fmt: skip

CATALOG: tuple[Entry, ...] = (
    GEOMETRY, TAPE, FEEDBACK, IQ, ESTIMATE, STATE, TRUTH, METRICS,
    SCENE, RANGE_DOPPLER, SCALARS, EVENTS, RUN_INFO,
)  # fmt: skip
RECORDED = tuple(e for e in CATALOG if e.pattern is not None)
