"""What the process loops of a distributed run share: the run context, readiness, helpers.

The loops are one module per role: ``node.run_node``, ``emulator.run_emulator``,
``coordinator.run_coordinator`` and ``recorder.run_recorder``. Each makes its actor from
the run's ``RunSetup`` (``crn_hil.run.setup``), exactly as ``engine.run_trial`` does, and
only moves messages: bus callbacks enqueue, and the loop feeds the actor one message at a
time in a fixed order (frames in order, nodes sorted by id), so the distributed run
computes exactly what ``engine.run_trial`` computes in one process.

Lockstep per frame k (control keys ``crn/<run>/ctl/*``, JSON; data keys = MCAP topics,
codec bytes):

1. CC -> ``/cc/feedback/{m}`` (the frame-k ``Release``'s inbox), then ``ctl/release``
   {frame, feedback: node ids in inbox order}.
2. node m: inbox complete -> ``Node.command`` -> ``ctl/node/{m}/select`` {frame, channel,
   gate, pointing}: its channel, gate start and beam azimuth.
3. emulator: every live node's command (or the per-frame timeout) -> ``EmulatorActor.step``
   -> ``/node/{m}/iq``, ``ctl/emitted`` {frame, dropped nodes} (+ ``ctl/true_sinr`` of
   frame k+1 for the oracle: its true SINR and target position), then ``/env/tape``,
   ``/truth/frame`` (+ ``/truth/geometry`` at 0).
4. node m: IQ -> ``Node.process`` -> ``/node/{m}/estimate``.
5. CC: every live node's estimate (or the timeout from ``ctl/emitted``; missing nodes are
   left out, and a node silent past the timeout is dropped for the rest of the run) ->
   ``Coordinator.step`` -> frame k+1's release (1.), then ``/cc/state`` and
   ``ctl/frame_done`` {frame, missing, late, fused: the node ids whose estimates it fused,
   feedback: frame k's inbox by node id}.

The recorder subscribes to every recorded data key and writes a frame once it has all of
it; ``frame_done`` tells it which estimates to record (one that came after the CC timed
its node out is not) and the inbox order of the frame's feedback.

Readiness (``Presence``): every process subscribes, then declares the liveliness token
``ctl/alive/<role>``; once it has seen the ``alive`` token of every process of the run it
declares ``ctl/ready/<role>``. The CC sends ``ctl/start`` only when every ``ready`` token
is up. Drain: CC -> ``ctl/eos``; the recorder, once every frame is written and the file
finished, -> ``ctl/ack``; then CC -> ``ctl/shutdown`` and everyone exits.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from crn_hil.errors import TransportError
from crn_hil.io.bus.transport import BusMessage, Transport
from crn_hil.io.log import codec, topics
from crn_hil.io.log.codec import RunInfo
from crn_hil.rf.geometry import Geometry
from crn_hil.run.setup import RunSetup
from crn_hil.scenario import Scenario, scenario_from_dict

POLL_S = 0.2
# the recorder reports its progress every WRITTEN_EVERY frames; the CC releases no frame
# more than MAX_BACKLOG_FRAMES ahead of it (~260 kB of tape and IQ per frame queue there)
WRITTEN_EVERY = 25
MAX_BACKLOG_FRAMES = 200
StopCheck = Callable[[], bool]


def js(d: Any) -> bytes:
    return json.dumps(d, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


@dataclass
class RunContext:
    """What every process derives (deterministically) from the run info."""

    info: RunInfo
    run: RunSetup  # what makes this process's actor

    @classmethod
    def from_info(cls, info: RunInfo, geometry: Geometry | None = None) -> RunContext:
        """``geometry``: default drawn from the seed; a replay passes the recorded one."""
        s = scenario_from_dict(info.scenario)
        return cls(info, RunSetup.build(s, info.policy, info.seed, info.params, geometry))

    @property
    def scenario(self) -> Scenario:
        return self.run.scenario

    @property
    def geometry(self) -> Geometry:
        return self.run.geometry

    @property
    def run_id(self) -> str:
        return self.info.run_id

    @property
    def nodes(self) -> int:
        return self.scenario.network.nodes

    @property
    def frames(self) -> int:
        return self.scenario.run.frames

    def key(self, topic: str) -> str:
        return topics.key_expr(self.run_id, topic)

    def ctl(self, name: str) -> str:
        return topics.control_key(self.run_id, name)

    def ctl_name(self, key: str) -> str | None:
        prefix = self.ctl("")
        return key[len(prefix) :] if key.startswith(prefix) else None

    def roles(self) -> set[str]:
        """The processes of the run (the hub aside)."""
        return {"recorder", "emulator", "cc"} | {f"node/{m}" for m in range(self.nodes)}


def fetch_run_info(t: Transport, run_id: str, timeout_s: float, stop: StopCheck | None = None):
    """The run info served by the recorder (retries until ``timeout_s``)."""
    key = topics.key_expr(run_id, topics.RUN_INFO_PATH)
    deadline = time.monotonic() + timeout_s
    while True:
        data = t.fetch(key, timeout_s=1.0)
        if data is not None:
            return codec.decode("crn_hil.RunInfo", data)
        if time.monotonic() > deadline:
            raise TransportError(
                f"no run info for run {run_id!r} within {timeout_s:g} s: start the recorder "
                "of that run (crn-hil recorder --run ...) or check --run"
            )
        if stop is not None and stop():
            raise TransportError("stopped while waiting for the run info")
        time.sleep(0.02)  # nobody serves it yet (the get came back empty at once)


def recv(t: Transport, stop: StopCheck | None, timeout_s: float = POLL_S) -> BusMessage | None:
    """The next message, or None after ``timeout_s``; raises if the parent is gone."""
    msg = t.recv(timeout_s)
    if msg is None and stop is not None and stop():
        raise TransportError("the parent process is gone; stopping")
    return msg


class PeerLost(TransportError):
    """Another process of the run is gone or silent: ``role`` names it (the one at fault)."""

    def __init__(self, message: str, role: str):
        super().__init__(message)
        self.role = role


def presence_key(ctx: RunContext, kind: str, zid: str, role: str) -> str:
    """``ctl/<kind>/<zid>/<role>`` (kind ``alive`` or ``ready``): a readiness token names
    the session that owns the role."""
    return ctx.ctl(f"{kind}/{zid}/{role}")


class Presence:
    """One process's view of who is in the run (liveliness tokens), and its readiness.

    ``announce()`` (after subscribing) declares ``ctl/alive/<zid>/<role>``. Once the
    ``alive`` token of every process of the run has been seen here, this process has also
    received their subscriptions (a session's declarations arrive in order), so what it
    publishes reaches them: it then declares ``ctl/ready/<zid>/<role>``. Tokens seen by
    the CC alone would not show that: with direct peer links, node m learns the emulator's
    subscriptions over its own link to the emulator, not through the CC.

    The first session whose ``alive`` token claims a role owns it for the run
    (``owners``): only that session's messages are taken as the role's
    (``crn_hil.io.bus.validation``), and a later claim by another session is ignored and
    counted (``foreign_claims``)."""

    def __init__(self, t: Transport, ctx: RunContext, role: str, *, watch_ready: bool = False):
        self.t, self.role = t, role
        self.alive_key = presence_key(ctx, "alive", t.zid, role)
        self.ready_key = presence_key(ctx, "ready", t.zid, role)
        self._alive, self._ready = ctx.ctl("alive/"), ctx.ctl("ready/")
        self.wanted = ctx.roles() - {role}
        self.owners: dict[str, str] = {role: t.zid}
        self.foreign_claims: list[str] = []  # "role by zid", in the order seen
        self.up: set[str] = set()
        self.ready: set[str] = set()
        self.announced = self.is_ready = False
        t.watch_alive(ctx.ctl("alive/**"))
        if watch_ready:
            t.watch_alive(ctx.ctl("ready/**"))

    def announce(self) -> None:
        self.t.declare_alive(self.alive_key)
        self.announced = True
        self._check()

    def owner(self, role: str) -> str | None:
        """The zid of the session that owns ``role`` (None before its token came)."""
        return self.owners.get(role)

    def _check(self) -> None:
        if self.announced and not self.is_ready and self.wanted <= self.up:
            self.t.declare_alive(self.ready_key)
            self.is_ready = True

    def _owned(self, zid: str, role: str, kind: str, claims: bool) -> bool:
        """Whether the session ``zid`` owns ``role``; an ``alive`` token (``claims``) of a
        role nobody owns yet makes it the owner."""
        if claims and kind == "alive":
            self.owners.setdefault(role, zid)
        if self.owners.get(role) == zid:
            return True
        if kind == "alive":
            self.foreign_claims.append(f"{role} by {zid}")
        return False

    def on(self, msg: BusMessage) -> str | None:
        """Track a liveliness message; returns the role whose ``alive`` token came or went
        (None for anything else, and for a token of a session that does not own its role)."""
        if msg.kind == "put":
            return None
        for prefix, roles in ((self._alive, self.up), (self._ready, self.ready)):
            if msg.key.startswith(prefix):
                zid, _, role = msg.key[len(prefix) :].partition("/")
                if not role or not self._owned(zid, role, msg.kind, roles is self.up):
                    return None
                (roles.add if msg.kind == "alive" else roles.discard)(role)
                self._check()
                return role if prefix == self._alive else None
        return None
