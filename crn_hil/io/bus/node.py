"""A radar node's process loop: its command (channel, gate, beam), then the DSP of its own IQ.

A node the CC drops from the run (``ctl/dropped``: silent past the frame timeout) ends
with an error that says so; one that loses the CC's liveliness token (the CC stopped, or
this node's link to the run was closed) ends too. The run goes on without it."""

from __future__ import annotations

from crn_hil.errors import TransportError
from crn_hil.io.bus.protocol import PeerLost, Presence, RunContext, StopCheck, js, recv
from crn_hil.io.bus.transport import Transport
from crn_hil.io.bus.validation import Inbound
from crn_hil.io.log import codec, topics
from crn_hil.messages import Feedback, IQBlock


def run_node(t: Transport, ctx: RunContext, m: int, stop: StopCheck | None = None) -> int:
    """Node m's process loop; returns the number of frames it processed."""
    if not 0 <= m < ctx.nodes:
        raise TransportError(f"--id {m}: this run has nodes 0..{ctx.nodes - 1}")
    fb_key, iq_key = ctx.key(topics.feedback(m)), ctx.key(topics.iq(m))
    rel_key, shut_key = ctx.ctl("release"), ctx.ctl("shutdown")
    drop_key = ctx.ctl("dropped")
    for k in (fb_key, iq_key, rel_key, shut_key, drop_key):
        t.subscribe(k)
    presence = Presence(t, ctx, f"node/{m}")
    inbound = Inbound(ctx, presence, f"node/{m}")
    node = ctx.run.node(m)
    presence.announce()
    sel_key = ctx.ctl(f"node/{m}/select")
    est_key = ctx.key(topics.estimate(m))
    fb: dict[int, list[Feedback]] = {}  # frame -> this node's feedback, as it arrived
    expected: dict[int, int] = {}  # frame -> how many feedback messages the release announced
    iqs: dict[int, IQBlock] = {}
    k, selected = 0, False
    while True:
        msg = recv(t, stop)
        got = None if msg is None or msg.kind != "put" else inbound.admit(msg)
        if got is not None:
            if msg.key == iq_key:
                iqs[got.frame] = got
            elif msg.key == fb_key:
                fb.setdefault(got.frame, []).append(got)
            elif msg.key == rel_key:  # who gets feedback in the frame
                expected[got["frame"]] = got["feedback"].count(m)
            elif msg.key == shut_key:
                return k
            elif msg.key == drop_key and got["node"] == m:
                raise TransportError(_dropped(m, got))
        elif msg is not None and presence.on(msg) == "cc" and msg.kind == "gone":
            if k >= ctx.frames:  # the run is over: its token may beat the shutdown message
                return k
            raise PeerLost(
                f"node {m}: the coordinator left the run at frame {k} (its liveliness token "
                "went: the coordinator stopped, or this node's link to the run was cut)",
                "cc",
            )
        while k < ctx.frames:
            if not selected:
                if k not in expected or len(fb.get(k, [])) < expected[k]:
                    break
                del expected[k]
                cmd = node.command(k, fb.pop(k, []))
                sel = {"frame": k, "channel": cmd.channel, "gate": cmd.gate_start}
                t.publish(sel_key, js(sel | {"pointing": cmd.pointing_rad}))
                selected = True
            else:
                block = iqs.pop(k, None)
                if block is None:
                    break
                t.publish(est_key, codec.encode(node.process(block)))
                k, selected = k + 1, False


def _dropped(m: int, d: dict) -> str:
    why = {
        "silent": "nothing of this node reached it within the frame timeout",
        "gone": "it lost this node's liveliness token",
    }[d["reason"]]
    return (
        f"node {m}: the coordinator dropped this node from the run at frame {d['frame']} "
        f"({why}); the run goes on without it"
    )
