"""The RF front-end emulator's process loop: every node's IQ, the tape and the truth.

A node is dropped for the rest of the run when its liveliness token goes, when its choice
does not come within the frame timeout, or when the CC says so (``ctl/dropped``); a choice
it sends after that is not used. ``ctl/emitted`` tells the CC how long the frame waited for
the nodes' choices and for whom."""

from __future__ import annotations

import time

from crn_hil.io.bus.defaults import DEFAULT_FRAME_TIMEOUT_S
from crn_hil.io.bus.protocol import (
    PeerLost,
    Presence,
    RunContext,
    StopCheck,
    js,
    recv,
)
from crn_hil.io.bus.transport import BusMessage, Transport
from crn_hil.io.bus.validation import Inbound
from crn_hil.io.log import codec, topics
from crn_hil.messages import NodeCommand
from crn_hil.rf.interference import InterferenceSource
from crn_hil.run.emulator import EmulatorActor, EmulatorStep


class _EmulatorLoop:
    """The emulator process between messages: the nodes' choices and the CC's releases by
    frame, who is gone, and the next frame to emit."""

    def __init__(self, t: Transport, ctx: RunContext, emu: EmulatorActor, frame_timeout_s: float):
        self.t, self.ctx, self.emu, self.frame_timeout_s = t, ctx, emu, frame_timeout_s
        m_count = ctx.nodes
        self.rel_key, self.start_key = ctx.ctl("release"), ctx.ctl("start")
        self.shut_key = ctx.ctl("shutdown")
        self.sel_keys = {ctx.ctl(f"node/{m}/select"): m for m in range(m_count)}
        self.iq_keys = [ctx.key(topics.iq(m)) for m in range(m_count)]
        self.emitted_key, self.truth_key = ctx.ctl("emitted"), ctx.ctl("true_sinr")
        self.sel: dict[int, dict[int, NodeCommand]] = {}  # frame -> node -> command
        self.rel: dict[int, dict] = {}  # frame -> the CC's release header
        self.dead: set[int] = set()
        self.gone: set[int] = set()  # the dropped nodes whose liveliness token went
        self.k = 0  # the next frame to emit
        self.wait_since: float | None = None  # when frame k started waiting for a choice
        self.dropped_key = ctx.ctl("dropped")
        self.rel_at: dict[int, float] = {}  # frame -> when its release came (monotonic s)
        self.last_choice: dict[int, tuple[float, int]] = {}  # frame -> (when, node): latest

    def subscriptions(self) -> tuple[str, ...]:
        keys = (self.ctx.ctl("node/*/select"), self.rel_key, self.start_key, self.shut_key)
        return (*keys, self.dropped_key)

    def on(self, msg: BusMessage, presence: Presence, inbound: Inbound) -> bool:
        """Take one message; True once the run is over for this process."""
        if msg.kind != "put":
            return self._presence(presence.on(msg), msg.kind)
        d = inbound.admit(msg)
        if d is None:  # foreign or malformed: counted and dropped
            return False
        m = self.sel_keys.get(msg.key)
        if m is not None and m in self.dead:  # dropped for the run: its choice is not used
            return False
        if m is not None:
            k, gate, pointing = d["frame"], int(d["gate"]), float(d["pointing"])
            self.sel.setdefault(k, {})[m] = NodeCommand(k, m, int(d["channel"]), gate, pointing)
            self.last_choice[k] = (time.monotonic(), m)
        elif msg.key == self.rel_key:
            self.rel[d["frame"]] = d
            self.rel_at[d["frame"]] = time.monotonic()
        elif msg.key == self.dropped_key:
            self._drop(d["node"])
        elif msg.key == self.start_key:
            self._put_truth(0, self.emu.first_truth())
        elif msg.key == self.shut_key:
            return True
        return False

    def _presence(self, role: str | None, kind: str) -> bool:
        if role is None or kind != "gone":
            return False
        if role == "cc":
            if self.k >= self.ctx.frames:  # the run is over: the token may beat shutdown
                return True
            raise PeerLost(f"emulator: the coordinator left the run at frame {self.k}", "cc")
        if role.startswith("node/"):
            self.gone.add(int(role.split("/")[1]))
            self._drop(int(role.split("/")[1]))
        return False

    def _drop(self, m: int) -> None:
        """Node m is out of the run; if the frame waits for its choice, it waited for it."""
        if m not in self.dead and self.k in self.rel and m not in self.sel.get(self.k, {}):
            self.last_choice[self.k] = (time.monotonic(), m)
        self.dead.add(m)

    def _choices(self, k: int) -> list[NodeCommand | None] | None:
        """Frame k's command per node (None: dropped), or None while a live node may still
        choose within the per-frame timeout."""
        have = self.sel.get(k, {})
        silent = [m for m in range(self.ctx.nodes) if m not in have and m not in self.dead]
        if silent:
            now = time.monotonic()
            if self.wait_since is None:
                self.wait_since = now
            if now - self.wait_since < self.frame_timeout_s:
                return None
            self.dead.update(silent)  # like the CC: dropped for the rest of the run
            self.last_choice[k] = (now, silent[0])  # the frame waited for it
        return [have.get(m) for m in range(self.ctx.nodes)]

    def pump(self) -> None:
        """Emit every frame whose release and choices are in."""
        while self.k < self.ctx.frames and self.k in self.rel:
            k = self.k
            choices = self._choices(k)
            if choices is None:
                break
            self.rel.pop(k)
            step = self.emu.step(k, choices)
            self.sel.pop(k, None)
            self._emit(k, step)
            self.k, self.wait_since = k + 1, None

    def _waited(self, k: int) -> dict:
        """How long frame k waited for the nodes' choices after its release, and for whom
        (the node whose choice came last)."""
        released = self.rel_at.pop(k, time.monotonic())
        when, node = self.last_choice.pop(k, (released, None))
        return {"waited_s": round(max(when - released, 0.0), 6), "waited_for": node}

    def _emit(self, k: int, step: EmulatorStep) -> None:
        # the lockstep path first (IQ to the nodes and the recorder, the oracle's truth to
        # the CC); the recorder-only topics after it, while the nodes compute
        out, t = step.output, self.t
        for block in out.blocks:
            t.publish(self.iq_keys[block.node], codec.encode(block))
        self._put_truth(k + 1, step.truth_next)
        emitted = {"frame": k, "dropped": sorted(self.dead), "gone": sorted(self.gone)}
        emitted |= self._waited(k)
        t.publish(self.emitted_key, js(emitted))
        if k == 0:
            t.publish(self.ctx.key(topics.GEOMETRY), codec.encode(self.ctx.geometry))
        t.publish(self.ctx.key(topics.TAPE), codec.encode(out.tape))
        t.publish(self.ctx.key(topics.TRUTH), codec.encode(out.truth))

    def _put_truth(self, j: int, truth) -> None:
        """Frame j's truth to the CC, if the policy needs it (``truth`` is None if not)."""
        if truth is None:
            return
        sinr = truth.sinr
        payload = {"frame": j, "shape": list(sinr.shape), "sinr": [float(x) for x in sinr.ravel()]}
        payload["target_m"] = [float(v) for v in truth.target_m]
        self.t.publish(self.truth_key, js(payload))


def run_emulator(
    t: Transport,
    ctx: RunContext,
    stop: StopCheck | None = None,
    frame_timeout_s: float = DEFAULT_FRAME_TIMEOUT_S,
    source: InterferenceSource | None = None,
) -> int:
    """The RF emulator's loop; returns the number of frames emitted. A node that is gone
    (liveliness token deleted) or silent past the per-frame timeout is dropped for the rest
    of the run; its IQ is still synthesised on its last channel (its transmitter assumed
    stuck there; channel 0 before any choice). ``source``: the interference (default
    synthesised from the seed; a replay passes the recorded tape,
    ``crn_hil.io.log.tape.RecordedTape``)."""
    loop = _EmulatorLoop(t, ctx, ctx.run.emulator(source), frame_timeout_s)
    for key in loop.subscriptions():
        t.subscribe(key)
    presence = Presence(t, ctx, "emulator")
    inbound = Inbound(ctx, presence, "emulator")
    presence.announce()
    while True:
        msg = recv(t, stop)
        if msg is not None and loop.on(msg, presence, inbound):
            return loop.k
        loop.pump()
