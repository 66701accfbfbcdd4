"""Every message a process takes off the bus, checked in one place: who sent it, what it holds.

``Inbound(ctx, presence)`` knows, for every key of the run, the role that publishes it
and what it carries. ``admit(msg)`` returns the decoded message (a codec message, or the
dict of a JSON control message) only if

* the sender is the session that owns the key's role: the zid in the put's attachment is
  the one whose readiness token claimed the role first (``Presence.owners``), and
* every field is valid for this run: node ids, channels, frame indices, array shapes,
  finite numbers, and for a control message exactly the fields of ``CONTROL_FIELDS``.

Anything else gives None: the message is dropped, counted by key and reason (``counts``;
the recorder writes them into the recording's ``crn-hil.bus`` metadata) and its first
instances are logged on stderr. A foreign or malformed message therefore changes nothing
that is recorded and can neither end nor abort the run. Zenoh's authentication keeps
other users' sessions out of the run altogether (``crn_hil.io.bus.security``); the sender
check here keeps a stray or duplicated process of the run from speaking for another role.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from crn_hil.io.bus.protocol import Presence, RunContext
from crn_hil.io.bus.transport import BusMessage
from crn_hil.io.log import codec, topics
from crn_hil.io.log.run_info import DROP_REASONS
from crn_hil.messages import DWELL_MODES
from crn_hil.rf.radar_equation import SUBARRAYS

MAX_CONTROL_BYTES = 1 << 20  # the largest control message (the oracle's M x N SINR) is ~40 kB
MAX_FEEDBACK_VALUES = 1 << 16
LOG_FIRST = 10  # rejections logged one by one; after that only counted
#: why the CC dropped a node (``ctl/dropped``): its liveliness token went (the process
#: ended, or Zenoh closed its silent link), or it sent nothing within the frame timeout

Check = Callable[[Any, RunContext], bool]


# -- field checks of the JSON control messages ---------------------------------------------------
def _int(v: Any) -> bool:
    return type(v) is int  # bool is an int subclass: True is not a frame index


def _frame(v: Any, ctx: RunContext) -> bool:
    return _int(v) and 0 <= v < ctx.frames


def _frame_count(v: Any, ctx: RunContext) -> bool:
    return _int(v) and 0 <= v <= ctx.frames


def _all_frames(v: Any, ctx: RunContext) -> bool:
    return _int(v) and v == ctx.frames


def _count(v: Any, ctx: RunContext) -> bool:
    return _int(v) and v >= 0


def _flag(v: Any, ctx: RunContext) -> bool:
    return type(v) is bool


def _channel(v: Any, ctx: RunContext) -> bool:
    return _int(v) and 0 <= v < ctx.scenario.channels.count


def _node_list(v: Any, ctx: RunContext) -> bool:
    return type(v) is list and all(_int(m) and 0 <= m < ctx.nodes for m in v)


def _node_set(v: Any, ctx: RunContext) -> bool:
    return _node_list(v, ctx) and len(set(v)) == len(v)


def _gate(v: Any, ctx: RunContext) -> bool:
    """A gate start (fast-time sample) whose gate fits in the PRI."""
    return _int(v) and 0 <= v <= ctx.scenario.pri_samples - ctx.scenario.radar.gate_samples


def _angle(v: Any, ctx: RunContext) -> bool:
    """A finite angle (rad)."""
    return _real(v)


def _position(v: Any, ctx: RunContext) -> bool:
    """A finite (x, y) in m."""
    return type(v) is list and len(v) == 2 and all(_real(x) for x in v)


def _node(v: Any, ctx: RunContext) -> bool:
    return _int(v) and 0 <= v < ctx.nodes


def _optional_node(v: Any, ctx: RunContext) -> bool:
    return v is None or _node(v, ctx)


def _seconds(v: Any, ctx: RunContext) -> bool:
    """A finite, non-negative duration (s)."""
    return _real(v) and v >= 0


def _drop_reason(v: Any, ctx: RunContext) -> bool:
    return v in DROP_REASONS


def _drops(v: Any, ctx: RunContext) -> bool:
    """{node as a string: why it was dropped}."""
    nodes = {str(m) for m in range(ctx.nodes)}
    return type(v) is dict and all(k in nodes and _drop_reason(r, ctx) for k, r in v.items())


def _mn_shape(v: Any, ctx: RunContext) -> bool:
    return v == [ctx.nodes, ctx.scenario.channels.count]


def _mn_finite(v: Any, ctx: RunContext) -> bool:
    n = ctx.nodes * ctx.scenario.channels.count
    return type(v) is list and len(v) == n and all(_real(x) for x in v)


def _real(x: Any) -> bool:
    return (type(x) is float or _int(x)) and math.isfinite(x)


def _counts(v: Any, ctx: RunContext) -> bool:
    """{key name: {reason: count}}: what a process rejected."""
    return type(v) is dict and all(
        type(k) is str and type(c) is dict and all(type(r) is str and _count(n, ctx)
                                                   for r, n in c.items())
        for k, c in v.items()
    )  # fmt: skip


#: every control message (``crn/<run>/ctl/<name>``) and its fields. A message with a field
#: missing or one not listed is rejected: a loop that sends a new field adds its check here
#: (as a node's command, ``select``, carries its gate and its beam).
CONTROL_FIELDS: dict[str, dict[str, Check]] = {
    "start": {"frames": _all_frames},
    "release": {"frame": _frame, "feedback": _node_list},
    "select": {"frame": _frame, "channel": _channel, "gate": _gate, "pointing": _angle},
    "emitted": {
        "frame": _frame,
        "dropped": _node_set,
        "gone": _node_set,
        "waited_s": _seconds,
        "waited_for": _optional_node,
    },
    "dropped": {"frame": _frame, "node": _node, "reason": _drop_reason},
    "true_sinr": {"frame": _frame, "shape": _mn_shape, "sinr": _mn_finite, "target_m": _position},
    "frame_done": {
        "frame": _frame,
        "missing": _node_set,
        "late_s": _seconds,
        "held_s": _seconds,
        "held_by": _optional_node,
        "fused": _node_set,
        "dropped": _drops,
        "feedback": _node_list,
    },
    "written": {"frames": _frame_count},
    "eos": {"frames": _all_frames, "rejected": _counts},
    "ack": {"frames": _frame_count, "messages": _count},
    "shutdown": {"acked": _flag},
}


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number")


def check_control(name: str, payload: bytes, ctx: RunContext) -> tuple[Any, str | None]:
    """(the decoded control message, None) or (None, why it is rejected)."""
    if len(payload) > MAX_CONTROL_BYTES:
        return None, f"{len(payload)} bytes"
    try:
        d = json.loads(payload, parse_constant=_no_constant)
    except (ValueError, RecursionError) as exc:  # UnicodeDecodeError is a ValueError
        return None, f"not JSON ({type(exc).__name__})"
    fields = CONTROL_FIELDS[name]
    if type(d) is not dict or set(d) != set(fields):
        got = sorted(d) if type(d) is dict else type(d).__name__
        return None, f"fields {got}, expected {sorted(fields)}"
    bad = [k for k, check in fields.items() if not check(d[k], ctx)]
    return (None, f"invalid {', '.join(bad)}") if bad else (d, None)


# -- content checks of the codec messages ----------------------------------------------------
def _finite(a: Any, shape: tuple[int, ...]) -> bool:
    arr = np.asarray(a)
    if arr.shape != shape or arr.dtype.kind not in "fiu":
        return False
    return bool(np.isfinite(arr).all())


def _shape(a: Any, shape: tuple[int, ...]) -> bool:
    return isinstance(a, np.ndarray) and a.shape == shape


def _optional_real(x: Any) -> bool:
    return x is None or _real(x)


@dataclass(frozen=True)
class _Dims:
    """The sizes every message of the run has (from its scenario)."""

    nodes: int
    channels: int
    frames: int
    cube: tuple[int, ...]  # (subarray, pulse, gate sample, I/Q)
    listen: tuple[int, ...]  # (channel, sample, I/Q)
    top_gate: int

    @classmethod
    def of(cls, ctx: RunContext) -> _Dims:
        s = ctx.scenario
        n, p, g = s.channels.count, s.radar.dwell_pulses, s.radar.gate_samples
        listen = (n, s.detection.listen_samples, 2)
        return cls(ctx.nodes, n, ctx.frames, (SUBARRAYS, p, g, 2), listen, s.pri_samples - g)

    def frame(self, k: Any) -> bool:
        return _int(k) and 0 <= k < self.frames

    def channel(self, n: Any) -> bool:
        return _int(n) and 0 <= n < self.channels


def _iq(b: Any, d: _Dims, m: int) -> list[str]:
    bad = [] if b.node == m else ["node"]
    bad += [] if d.channel(b.channel) else ["channel"]
    bad += [] if _int(b.gate_start) and 0 <= b.gate_start <= d.top_gate else ["gate_start"]
    bad += [] if _real(b.pointing_rad) else ["pointing_rad"]
    bad += [] if _shape(b.cube, d.cube) else ["cube shape"]
    bad += [] if _shape(b.listen, d.listen) else ["listen shape"]
    scales = (b.cube_scale, b.listen_scale)
    return bad + ([] if all(_real(x) and x >= 0 for x in scales) else ["scale"])


def _estimate(e: Any, d: _Dims, m: int) -> list[str]:
    bad = [] if e.node == m else ["node"]
    bad += [] if d.channel(e.channel) else ["channel"]
    bad += [] if type(e.detected) is bool and type(e.collided) is bool else ["flags"]
    optional = (e.range_m, e.radial_velocity_mps, e.sin_angle, e.sinr_db, e.post_sinr_db,
                e.range_sigma_m, e.velocity_sigma_mps, e.sin_angle_sigma)  # fmt: skip
    bad += [] if all(_optional_real(x) for x in optional) else ["measurement not finite"]
    bad += [] if _real(e.noise_power_w) and e.noise_power_w >= 0 else ["noise_power_w"]
    sensed = e.sensed_power_w
    ok = len(sensed) == d.channels and all(_real(x) and x >= 0 for x in sensed)
    bad += [] if ok else ["sensed_power_w"]
    bad += [] if _int(e.gate_start) and 0 <= e.gate_start <= d.top_gate else ["gate_start"]
    bad += [] if _real(e.pointing_rad) else ["pointing_rad"]
    bad += [] if e.dwell_mode in DWELL_MODES else ["dwell_mode"]
    counts = (e.track_losses, e.acquisitions)
    return bad + ([] if all(_int(c) and c >= 0 for c in counts) else ["track counts"])


def _feedback(f: Any, d: _Dims, m: int) -> list[str]:
    bad = [] if f.node == m else ["node"]
    bad += [] if isinstance(f.kind, str) and 0 < len(f.kind) <= 64 else ["kind"]
    bad += [] if type(f.counted) is bool else ["counted"]
    ok = len(f.values) <= MAX_FEEDBACK_VALUES and all(_real(x) for x in f.values)
    return bad + ([] if ok else ["values"])


def _state(s: Any, d: _Dims, m: int) -> list[str]:
    bad = [] if _finite(s.position_m, (2,)) and _finite(s.velocity_mps, (2,)) else ["state"]
    bad += [] if _finite(s.covariance, (16,)) else ["covariance"]
    return bad + ([] if _int(s.detections) and 0 <= s.detections <= d.nodes else ["detections"])


def _tape(t: Any, d: _Dims, m: int) -> list[str]:
    bad = [] if _shape(t.iq, (d.channels, *d.cube)) else ["iq shape"]
    per_channel = _finite(t.scale, (d.channels,)) and _finite(t.level_w, (d.channels,))
    bad += [] if per_channel else ["scale or level_w"]
    return bad + ([] if _finite(t.node_gain, (d.nodes, d.channels)) else ["node_gain"])


def _truth(t: Any, d: _Dims, m: int) -> list[str]:
    two, per_node = (2,), (d.nodes,)
    ok = _finite(t.target_m, two) and _finite(t.target_velocity_mps, two)
    ok = ok and _finite(t.ranges_m, per_node) and _finite(t.chosen_sinr, per_node)
    ok = ok and _finite(t.sinr, (d.nodes, d.channels)) and _shape(t.collided, per_node)
    ok = ok and _finite(t.beam_gain, per_node)
    return [] if ok else ["arrays"]


def _geometry(g: Any, d: _Dims, m: int) -> list[str]:
    ok = _finite(g.nodes_m, (d.nodes, 2)) and _finite(g.boresight_rad, (d.nodes,))
    ok = ok and _finite(g.target_start_m, (2,)) and _finite(g.target_velocity_mps, (2,))
    return [] if ok else ["arrays"]


#: per data topic pattern: the role that publishes it and the check of its content
_DATA: dict[str, tuple[str, Callable[[Any, _Dims, int], list[str]]]] = {
    "/node/{m}/iq": ("emulator", _iq),
    "/node/{m}/estimate": ("node/{m}", _estimate),
    "/cc/feedback/{m}": ("cc", _feedback),
    topics.STATE: ("cc", _state),
    topics.TAPE: ("emulator", _tape),
    topics.TRUTH: ("emulator", _truth),
    topics.GEOMETRY: ("emulator", _geometry),
}
#: per control message: the role that publishes it ("node/{m}": each node its own key)
_CONTROL_OWNER = {"select": "node/{m}", "emitted": "emulator", "true_sinr": "emulator",
                  "written": "recorder", "ack": "recorder"}  # fmt: skip


@dataclass(frozen=True)
class _Rule:
    name: str  # the key without its run prefix, for the counts
    owner: str
    data: tuple[str, Callable[[Any, _Dims, int], list[str]], int] | None  # schema, check, m
    control: str | None  # the CONTROL_FIELDS entry


def _rules(ctx: RunContext) -> dict[str, _Rule]:
    out: dict[str, _Rule] = {}
    per_node = range(ctx.nodes)
    for pattern, (owner, check) in _DATA.items():
        for m in per_node if "{m}" in pattern else [-1]:
            topic = pattern.format(m=m)
            data = (topics.schema_of(topic), check, m)
            out[ctx.key(topic)] = _Rule(topic[1:], owner.format(m=m), data, None)
    for name in CONTROL_FIELDS:
        owner = _CONTROL_OWNER.get(name, "cc")
        for m in per_node if "{m}" in owner else [-1]:
            path = f"node/{m}/{name}" if m >= 0 else name
            out[ctx.ctl(path)] = _Rule(f"ctl/{path}", owner.format(m=m), None, name)
    return out


class Inbound:
    """The sender and content check every loop applies to what it receives (see the module
    docstring). ``role``: this process (it names the log lines)."""

    def __init__(self, ctx: RunContext, presence: Presence, role: str):
        self.ctx, self.presence, self.role = ctx, presence, role
        self.dims = _Dims.of(ctx)
        self.rules = _rules(ctx)
        self.counts: dict[str, dict[str, int]] = {}  # key name -> reason kind -> count
        self.reported: dict[str, dict] = {}  # role -> the counts it reported (the CC's eos)
        self._zids: dict[str, str] = {}
        self.rejected = 0

    def _zid(self, sender: str) -> str:
        zid = self._zids.get(sender)
        if zid is None:
            _, sep, tail = sender.rpartition("zid=")
            zid = self._zids.setdefault(sender, tail.split("|", 1)[0] if sep else "")
        return zid

    def admit(self, msg: BusMessage) -> Any:
        """The decoded message if it comes from its key's owner and is valid, else None."""
        rule = self.rules.get(msg.key)
        if rule is None:
            return self._reject(msg.key, "unknown", "no such key in this run", msg.sender)
        owner = self.presence.owner(rule.owner)
        if owner is None or self._zid(msg.sender) != owner:
            why = f"not from the session that owns {rule.owner}"
            return self._reject(rule.name, "foreign", why, msg.sender)
        if rule.control is not None:
            obj, why = check_control(rule.control, msg.payload, self.ctx)
        else:
            obj, why = self._data(rule, msg.payload)
        if why is not None:
            return self._reject(rule.name, "malformed", why, msg.sender)
        if rule.control is not None and "rejected" in obj:
            self.reported[rule.owner] = obj["rejected"]
        return obj

    def _data(self, rule: _Rule, payload: bytes) -> tuple[Any, str | None]:
        schema, check, m = rule.data  # type: ignore[misc]
        try:
            obj = codec.decode(schema, payload)
        except Exception as exc:  # any failure to parse is the sender's, never this process's
            return None, f"cannot decode ({type(exc).__name__})"
        frame = getattr(obj, "frame", 0)  # the geometry has no frame
        try:
            bad = ([] if self.dims.frame(frame) else ["frame"]) + check(obj, self.dims, m)
        except (TypeError, ValueError, AttributeError) as exc:
            bad = [f"content ({type(exc).__name__})"]
        return (None, f"invalid {', '.join(bad)}") if bad else (obj, None)

    def _reject(self, name: str, kind: str, why: str, sender: str) -> None:
        per_key = self.counts.setdefault(name, {})
        per_key[kind] = per_key.get(kind, 0) + 1
        self.rejected += 1
        if self.rejected <= LOG_FIRST:
            who = sender or "an unnamed sender"
            print(f"{self.role}: rejected a message on {name} from {who}: {why}",
                  file=sys.stderr, flush=True)  # fmt: skip
        return None

    def metadata(self) -> dict[str, str]:
        """For the ``crn-hil.bus`` metadata: what this process and the processes that
        reported to it rejected (``rejected``: role -> key -> reason -> count), and the
        readiness tokens that claimed a role another session owned (``foreign_claims``)."""
        rejected = self.reported | {self.role: self.counts}
        return {
            "rejected": json.dumps(rejected, sort_keys=True, separators=(",", ":")),
            "foreign_claims": json.dumps(self.presence.foreign_claims, separators=(",", ":")),
        }
