"""The coordinator's (CC) process loop: readiness, lockstep release, fusion, drain.

The CC actor (``crn_hil.run.coordinator.Coordinator``, made by the run's ``RunSetup``)
does the work; this loop waits for its inputs, times them out, and publishes its outputs.

A node that is gone (its liveliness token went: the process ended, or Zenoh closed its
silent link) or sends nothing within the frame timeout is dropped for the rest of the run:
the CC publishes ``ctl/dropped`` before the next release (the emulator stops waiting for
it, the node itself ends) and fuses nothing it sends after that. Per frame, ``frame_done``
tells the recorder how long the frame waited for its nodes and for whom (``held_s``,
``held_by``) and, with real-time pacing, how far past its deadline it ended (``late_s``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from crn_hil.errors import TransportError
from crn_hil.io.bus.defaults import (
    DEFAULT_DRAIN_TIMEOUT_S,
    DEFAULT_FRAME_TIMEOUT_S,
    DEFAULT_STARTUP_TIMEOUT_S,
)
from crn_hil.io.bus.protocol import (
    MAX_BACKLOG_FRAMES,
    POLL_S,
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
from crn_hil.messages import NodeEstimate
from crn_hil.policies.base import TruthAhead
from crn_hil.run.coordinator import Release

EMULATOR_GRACE_S = 5.0  # beyond the emulator's own frame timeout, before it counts as stuck


@dataclass
class CoordinatorReport:
    frames: int = 0
    missing: dict[int, list[int]] = field(default_factory=dict)
    late_frames: int = 0
    dropped: dict[int, tuple[int, str]] = field(default_factory=dict)  # node: (frame, why)
    acked: bool = False


@dataclass(frozen=True)
class _Emitted:
    """The emulator's ``ctl/emitted`` of a frame, with when it came (monotonic s)."""

    dropped: list[int]
    gone: list[int]  # those whose liveliness token went (the others were silent)
    waited_s: float  # how long the emulator waited for the last node's choice
    waited_for: int | None  # that node
    t: float


@dataclass(frozen=True)
class Hold:
    """How long a frame waited for its nodes, release to the last estimate (or the
    timeout), and for whom: the node whose choice (at the emulator) or estimate came last,
    whichever wait was longer."""

    s: float
    by: int | None


class _CoordinatorLoop:
    """The CC process between messages: the estimates, true SINRs and emission notices by
    frame, who is gone, and how far the recorder has written."""

    def __init__(self, t: Transport, ctx: RunContext, stop: StopCheck | None, frame_timeout_s):
        self.t, self.ctx, self.stop, self.frame_timeout_s = t, ctx, stop, frame_timeout_s
        self.emulator_wait_s = frame_timeout_s + EMULATOR_GRACE_S
        self.est_keys = {ctx.key(topics.estimate(m)): m for m in range(ctx.nodes)}
        self.truth_key, self.ack_key = ctx.ctl("true_sinr"), ctx.ctl("ack")
        self.emitted_key, self.written_key = ctx.ctl("emitted"), ctx.ctl("written")
        for key in (
            *self.est_keys,
            self.truth_key,
            self.ack_key,
            self.emitted_key,
            self.written_key,
        ):
            t.subscribe(key)
        self.presence = Presence(t, ctx, "cc", watch_ready=True)
        self.inbound = Inbound(ctx, self.presence, "cc")
        self.dead: set[int] = set()
        self.est: dict[int, dict[int, tuple[NodeEstimate, float]]] = {}  # with arrival time
        self.truth: dict[int, TruthAhead] = {}
        self.emitted: dict[int, _Emitted] = {}
        self.released_at = 0.0  # when the frame being gathered was released (monotonic s)
        self.gone: dict[int, float] = {}  # node -> when its liveliness token went
        self.report = CoordinatorReport()
        self.fused = 0  # frames before this one are fused
        self.written = 0  # frames the recorder has written (as it last reported)

    def handle(self, msg: BusMessage | None) -> None:
        if msg is None:
            return
        if msg.kind != "put":
            self._presence(msg)
            return
        d = self.inbound.admit(msg)
        if d is None:  # foreign or malformed: counted and dropped
            return
        if msg.key in self.est_keys:
            # one that comes after its frame was fused, or from a dropped node, is not fused
            if d.frame >= self.fused and d.node not in self.dead:
                self.est.setdefault(d.frame, {})[d.node] = (d, time.monotonic())
        elif msg.key == self.emitted_key:
            self.emitted[d["frame"]] = _Emitted(
                d["dropped"], d["gone"], d["waited_s"], d["waited_for"], time.monotonic()
            )
        elif msg.key == self.truth_key:
            sinr = np.array(d["sinr"], dtype=float).reshape(d["shape"])
            self.truth[d["frame"]] = TruthAhead(d["frame"], sinr, np.array(d["target_m"]))
        elif msg.key == self.written_key:
            self.written = d["frames"]
        elif msg.key == self.ack_key:
            self.report.acked = True

    def _presence(self, msg: BusMessage) -> None:
        role = self.presence.on(msg)
        if role is None or msg.kind != "gone":
            return
        if role.startswith("node/"):
            self.dead.add(int(role.split("/")[1]))
            self.gone.setdefault(int(role.split("/")[1]), time.monotonic())
        elif role in ("emulator", "recorder") and not self.report.acked:
            raise PeerLost(
                f"coordinator: the {role} left the run at frame {self.report.frames}", role
            )

    def next_message(self) -> None:
        self.handle(recv(self.t, self.stop))

    def wait_for(self, have: Callable[[], bool], what: str, timeout_s: float, role: str) -> None:
        """Wait for ``have()``; ``role``, the process that should make it true, is named as
        the one at fault if it does not within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while not have():
            if time.monotonic() > deadline:
                raise PeerLost(f"coordinator: {what} within {timeout_s:g} s; stopping", role)
            self.next_message()

    def await_start(self, startup_timeout_s: float, also_wait_for: tuple[str, ...]) -> None:
        """Every process up, subscribed and aware of the others' subscriptions; then
        ``ctl/start``."""
        ctx, presence = self.ctx, self.presence
        workers, extra = ctx.roles() - {"cc"}, set(also_wait_for)
        deadline = time.monotonic() + startup_timeout_s
        while not (workers <= presence.ready and extra <= presence.up):
            if time.monotonic() > deadline:
                down = sorted((workers | extra) - presence.up)
                if down:
                    raise TransportError(
                        f"coordinator: {', '.join(down)} not up after {startup_timeout_s:g} s; "
                        f"start them with --run {ctx.run_id}"
                    )
                raise TransportError(
                    f"coordinator: {', '.join(sorted(workers - presence.ready))} up but not "
                    f"ready after {startup_timeout_s:g} s (they do not see every process of "
                    "the run: with --peer-listen, can every peer reach the others' endpoints?)"
                )
            self.next_message()
        self.t.publish(ctx.ctl("start"), js({"frames": ctx.frames}))

    def wait_truth(self, j: int) -> TruthAhead:
        what = f"no truth of frame {j} from the emulator"
        self.wait_for(lambda: j in self.truth, what, self.emulator_wait_s, "emulator")
        return self.truth.pop(j)

    def gather(self, k: int) -> tuple[list[NodeEstimate], Hold]:
        """Frame k's estimates in node order: every live node's, or those in by the timeout
        (the others are dropped for the rest of the run); and how long the frame waited."""
        # the per-frame timeout runs from the IQ's emission: the emulator applies its own
        # to the nodes' selections (and the nodes it dropped are dropped here too)
        what = f"no IQ of frame {k} from the emulator"
        self.wait_for(lambda: k in self.emitted, what, self.emulator_wait_s, "emulator")
        emitted = self.emitted.pop(k)
        self.dead.update(emitted.dropped)
        for m in emitted.gone:
            self.gone.setdefault(m, emitted.t)
        since, timed_out = time.monotonic(), []
        while True:
            got = self.est.get(k, {})
            waiting = [m for m in range(self.ctx.nodes) if m not in got and m not in self.dead]
            if not waiting:
                break
            if time.monotonic() - since > self.frame_timeout_s:
                timed_out = waiting  # silent past the deadline: dropped for the run
                self.dead.update(waiting)
                break
            self.next_message()
        got = self.est.pop(k, {})
        self.fused = k + 1
        for m in range(self.ctx.nodes):
            if m not in got:
                self.report.missing.setdefault(m, []).append(k)
        self._announce_drops(k)
        hold = self._hold(emitted, since, got, timed_out)
        return [got[m][0] for m in sorted(got)], hold

    def _hold(self, emitted: _Emitted, since: float, got, timed_out: list[int]) -> Hold:
        """Frame's wait (see ``Hold``): release to now; the longer of the emulator's wait
        for a choice and this loop's wait for an estimate names the node."""
        now = time.monotonic()
        waits = [(t - since, m) for m, (_, t) in got.items()]
        waits += [(now - since, m) for m in timed_out]
        # a node whose token went while the frame waited for its estimate
        waits += [(t - since, m) for m, t in self.gone.items() if m not in got and t > since]
        est_wait, est_by = max(waits, default=(0.0, None))
        by = emitted.waited_for if emitted.waited_s >= est_wait else est_by
        return Hold(now - self.released_at, by)

    def _announce_drops(self, k: int) -> None:
        """``ctl/dropped`` for every node dropped since the last frame: before the next
        release, so that the emulator does not wait for it again."""
        for m in sorted(self.dead - set(self.report.dropped)):
            why = "gone" if m in self.gone else "silent"
            self.report.dropped[m] = (k, why)
            self.t.publish(self.ctx.ctl("dropped"), js({"frame": k, "node": m, "reason": why}))

    def release(self, rel: Release) -> None:
        """The frame's feedback, each message on its node's key, then who got feedback (so a
        node knows what to wait for) to the nodes and the emulator."""
        for msg in rel.inbox:
            self.t.publish(self.ctx.key(topics.feedback(msg.node)), codec.encode(msg))
        header = {"frame": rel.frame, "feedback": _addressees(rel)}
        self.t.publish(self.ctx.ctl("release"), js(header))
        self.released_at = time.monotonic()

    def hold_for_recorder(self, k: int, drain_timeout_s: float) -> None:
        """Release frame k no more than ``MAX_BACKLOG_FRAMES`` ahead of the recorder."""
        if k - self.written > MAX_BACKLOG_FRAMES:
            behind = f"the recorder did not catch up from {k - self.written} frames behind"

            def caught_up() -> bool:
                return k - self.written <= MAX_BACKLOG_FRAMES

            self.wait_for(caught_up, behind, drain_timeout_s, "recorder")

    def pace(self, due: float) -> float:
        """Wait for the monotonic time ``due``; how far (s) it had already passed (0.0: in
        time; more: a late frame, a missed deadline)."""
        late_s = max(time.monotonic() - due, 0.0)
        self.report.late_frames += late_s > 0
        while time.monotonic() < due:
            time.sleep(min(due - time.monotonic(), POLL_S))
        return late_s

    def frame_done(self, rel: Release, fused: list[NodeEstimate], hold: Hold, late_s: float):
        """Frame ``rel.frame`` is fused: for the recorder (which of the estimates it has to
        record, in what order the frame's feedback was sent, how long the frame waited and
        how late it ended) and the hub's progress."""
        nodes = [e.node for e in fused]
        missing = [m for m in range(self.ctx.nodes) if m not in nodes]
        header = {"frame": rel.frame, "missing": missing, "fused": nodes}
        # the nodes dropped in this frame, for the recording's events
        drops = self.report.dropped.items()
        header["dropped"] = {str(m): why for m, (f, why) in sorted(drops) if f == rel.frame}
        header |= {"late_s": round(late_s, 6), "held_s": round(hold.s, 6), "held_by": hold.by}
        self.t.publish(self.ctx.ctl("frame_done"), js(header | {"feedback": _addressees(rel)}))
        self.report.frames = rel.frame + 1

    def drain(self, drain_timeout_s: float) -> None:
        """The recorder acknowledges once it has written (and finished) everything."""
        # what this process rejected goes into the recording with the recorder's own count
        eos = {"frames": self.ctx.frames, "rejected": self.inbound.counts}
        self.t.publish(self.ctx.ctl("eos"), js(eos))
        deadline = time.monotonic() + drain_timeout_s
        while not self.report.acked and time.monotonic() < deadline:
            self.next_message()
        self.t.publish(self.ctx.ctl("shutdown"), js({"acked": self.report.acked}))
        if not self.report.acked:
            raise PeerLost(
                f"coordinator: no drain ack from the recorder in {drain_timeout_s} s", "recorder"
            )


def _addressees(rel: Release) -> list[int]:
    return [msg.node for msg in rel.inbox]


def run_coordinator(
    t: Transport,
    ctx: RunContext,
    stop: StopCheck | None = None,
    *,
    frame_timeout_s: float = DEFAULT_FRAME_TIMEOUT_S,
    startup_timeout_s: float = DEFAULT_STARTUP_TIMEOUT_S,
    drain_timeout_s: float = DEFAULT_DRAIN_TIMEOUT_S,
    realtime: bool = False,
    also_wait_for: tuple[str, ...] = (),
) -> CoordinatorReport:
    """The CC's loop: readiness, lockstep release, fusion, drain, shutdown.

    ``also_wait_for``: more ``ctl/alive/<role>`` tokens to wait for before frame 0 (the
    hub's progress subscriber). The emulator waits up to ``frame_timeout_s`` for a silent
    node's choice, so the CC gives it that plus ``EMULATOR_GRACE_S`` for a frame's IQ (and
    the oracle's true SINR) before it stops the run."""
    loop = _CoordinatorLoop(t, ctx, stop, frame_timeout_s)
    loop.presence.announce()
    cc, frames, needs_truth = ctx.run.coordinator(), ctx.frames, ctx.run.needs_truth
    loop.await_start(startup_timeout_s, also_wait_for)
    release = cc.start(loop.wait_truth(0) if needs_truth else None)
    loop.release(release)
    t0 = time.monotonic()
    for k in range(frames):
        fused, hold = loop.gather(k)
        truth_next = loop.wait_truth(k + 1) if needs_truth and k + 1 < frames else None
        state, next_release = cc.step(k, fused, truth_next)
        late_s = loop.pace(t0 + (k + 1) * ctx.scenario.frame_s) if realtime else 0.0
        if k + 1 < frames:  # the lockstep path first; the recorder's state and header after it
            loop.hold_for_recorder(k + 1, drain_timeout_s)  # let a slow recorder catch up
            loop.release(next_release)
        t.publish(ctx.key(topics.STATE), codec.encode(state))  # before frame_done: in order
        loop.frame_done(release, fused, hold, late_s)
        release = next_release
    loop.drain(drain_timeout_s)
    return loop.report
