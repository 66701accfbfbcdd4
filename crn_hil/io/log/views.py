"""Foxglove views of a frame: 3D scene, range-Doppler images, plot scalars, events (``/viz/*``).

Derived only from messages that are in the log anyway (IQ, estimates, track state, truth,
metrics), so a recorder fed from the bus can compute them too. Built with foxglove-sdk's
message classes (``.encode()`` gives protobuf bytes matching ``.get_schema()``).
"""

from __future__ import annotations

import colorsys
import json
from dataclasses import dataclass, field

import numpy as np
from foxglove.messages import (
    Color,
    CubePrimitive,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    Quaternion,
    RawImage,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from crn_hil.dsp.range_doppler import normalise_db, range_doppler_db_many
from crn_hil.io.log.events import Event
from crn_hil.messages import IQBlock, NodeEstimate, TrackState
from crn_hil.rf.emulator import FrameTruth
from crn_hil.rf.geometry import Geometry

FRAME_ID = "world"
_IDENTITY = Quaternion(x=0, y=0, z=0, w=1)


def channel_color(channel: int, channels: int, alpha: float = 1.0) -> Color:
    r, g, b = colorsys.hsv_to_rgb(channel / max(channels, 1), 0.85, 0.95)
    return Color(r=r, g=g, b=b, a=alpha)


def _ts(t_ns: int) -> Timestamp:
    return Timestamp(t_ns // 1_000_000_000, t_ns % 1_000_000_000)


def _pose(x: float, y: float, z: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=float(x), y=float(y), z=float(z)), orientation=_IDENTITY)


def scene_update(
    t_ns: int,
    geometry: Geometry,
    truth: FrameTruth,
    state: TrackState,
    estimates: list[NodeEstimate],
    channels: int,
) -> bytes:
    """Nodes (cubes, labelled with their channel), target truth (green sphere), CC track
    (white sphere) and node->track lines coloured by channel (faint when not detected)."""
    ts = _ts(t_ns)
    cubes, texts, lines = [], [], []
    tx, ty = (float(v) for v in state.position_m)
    for est in estimates:
        x, y = (float(v) for v in geometry.nodes_m[est.node])
        col = channel_color(est.channel, channels)
        cubes.append(
            CubePrimitive(pose=_pose(x, y, 50), size=Vector3(x=200, y=200, z=100), color=col)
        )
        texts.append(
            TextPrimitive(
                pose=_pose(x, y, 250),
                billboard=True,
                font_size=14,
                scale_invariant=True,
                color=Color(r=1, g=1, b=1, a=1),
                text=f"node {est.node} ch {est.channel}" + ("" if est.detected else " (no det)"),
            )
        )
        lines.append(
            LinePrimitive(
                type=LinePrimitiveLineType.LineStrip,
                pose=_pose(0, 0),
                thickness=3,
                scale_invariant=True,
                points=[Point3(x=x, y=y, z=50), Point3(x=tx, y=ty, z=50)],
                color=channel_color(est.channel, channels, 1.0 if est.detected else 0.25),
            )
        )
    gx, gy = (float(v) for v in truth.target_m)
    entities = [
        SceneEntity(timestamp=ts, frame_id=FRAME_ID, id="nodes", cubes=cubes, texts=texts),
        SceneEntity(timestamp=ts, frame_id=FRAME_ID, id="links", lines=lines),
        SceneEntity(
            timestamp=ts,
            frame_id=FRAME_ID,
            id="target_truth",
            spheres=[
                SpherePrimitive(
                    pose=_pose(gx, gy, 50),
                    size=Vector3(x=150, y=150, z=150),
                    color=Color(r=0.1, g=0.9, b=0.2, a=0.9),
                )
            ],
        ),
        SceneEntity(
            timestamp=ts,
            frame_id=FRAME_ID,
            id="track",
            spheres=[
                SpherePrimitive(
                    pose=_pose(tx, ty, 50),
                    size=Vector3(x=100, y=100, z=100),
                    color=Color(r=1, g=1, b=1, a=0.9),
                )
            ],
        ),
    ]
    return SceneUpdate(entities=entities).encode()


def range_doppler_images(t_ns: int, blocks: list[IQBlock], pulse_samples: int) -> list[bytes]:
    """One 32FC1 image per block: rows = Doppler bins (zero Doppler in the middle), columns
    = range gate samples from ``gate_start``; 40 dB below the peak = black, the peak = white.
    The maps of all blocks are computed in one batched call."""
    maps = range_doppler_db_many(blocks, pulse_samples)
    out = []
    for block, db in zip(blocks, maps, strict=True):
        img = normalise_db(db)
        h, w = img.shape
        out.append(
            RawImage(
                timestamp=_ts(t_ns),
                frame_id=f"node{block.node}",
                width=w,
                height=h,
                encoding="32FC1",
                step=w * 4,
                data=np.ascontiguousarray(img, dtype="<f4").tobytes(),
            ).encode()
        )
    return out


_LEVELS = {lv.value: lv for lv in (LogLevel.Debug, LogLevel.Info, LogLevel.Warning, LogLevel.Error)}


def log_messages(t_ns: int, events: list[Event]) -> list[bytes]:
    """One ``foxglove.Log`` per event, stamped with the frame's log time."""
    ts = _ts(t_ns)
    return [
        Log(timestamp=ts, level=_LEVELS[e.level], message=e.message, name=e.name).encode()
        for e in events
    ]


def _db(x: float) -> float:
    return float(10 * np.log10(x))


@dataclass
class ScalarView:
    """Running sums for the plot scalars (cumulative regret, F_a)."""

    nodes: int
    cum_regret: float = 0.0
    feedback_sum: int = 0
    frames: int = 0
    last: dict = field(default_factory=dict)

    def encode(
        self,
        frame: int,
        estimates: list[NodeEstimate],
        truth: FrameTruth,
        metrics: dict,
        node_state: list[str],
    ) -> bytes:
        """The frame's plot scalars; ``node_state``: each node's state (events.NODE_STATES)."""
        self.frames += 1
        self.cum_regret += float(metrics["regret"])
        self.feedback_sum += int(metrics["feedback_values"])
        d = {
            "frame": frame,
            "channel": [int(e.channel) for e in estimates],
            "detected": [bool(e.detected) for e in estimates],
            "collided": [bool(c) for c in truth.collided],
            "node_state": list(node_state),
            "dwell_mode": [e.dwell_mode or None for e in estimates],
            "sinr_est_db": [
                float(e.sinr_db) if e.sinr_db is not None and e.detected else None
                for e in estimates
            ],
            "sinr_true_db": [_db(g) for g in truth.chosen_sinr],
            "feedback_values": int(metrics["feedback_values"]),
            "feedback_avg": self.feedback_sum / (self.nodes * self.frames),
            "regret": float(metrics["regret"]),
            "cumulative_regret": self.cum_regret,
            "position_error_m": float(metrics["position_error_m"]),
        }
        self.last = d
        return json.dumps(d, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()
