"""The link-loss and deadline bookkeeping of the bus loops, in one process (no sockets).

Every loop runs in a thread over the in-process transport; a node's transport is slowed
down to stand for a link that holds its messages up. A node late by less than the frame
timeout costs time, not data (the in-process bytes; the frame listed as held up, and as a
missed deadline when paced); a node silent past it is dropped once, for the rest of the
run: the CC says so before the next release, the emulator does not wait for it again, the
node ends, and what it sends after that is not recorded. The ``crn-hil.bus`` fields parse
and ``crn-hil info`` shows them.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest
from log_events import recorded_events
from test_distributed import _info, _inproc_log

from crn_hil.cli.info import _link_lines, _ranges
from crn_hil.errors import RecordingError, TransportError
from crn_hil.io.bus import protocol
from crn_hil.io.bus.coordinator import run_coordinator
from crn_hil.io.bus.emulator import run_emulator
from crn_hil.io.bus.node import run_node
from crn_hil.io.bus.recorder import HELD_S, run_recorder
from crn_hil.io.bus.transport import InprocHub
from crn_hil.io.log import topics
from crn_hil.io.log.diff import first_difference
from crn_hil.io.log.events import ERROR
from crn_hil.io.log.reader import bus_report, open_run_log, parse_bus_report

POLICY = "h-etp"
FRAMES = 15


class _Slow:
    """A node's transport whose estimate of frame ``frame`` leaves ``delay_s`` late."""

    def __init__(self, t, frame: int, delay_s: float):
        self.t, self.frame, self.delay_s = t, frame, delay_s
        self.sender_id, self.zid = t.sender_id, t.zid

    def __getattr__(self, name):
        return getattr(self.t, name)

    def publish(self, key, payload):
        if key.endswith("/estimate") and _frame_of(payload) == self.frame:
            time.sleep(self.delay_s)
        self.t.publish(key, payload)


def _frame_of(payload: bytes) -> int:
    from crn_hil.io.log import codec

    return codec.decode("crn_hil.NodeEstimate", payload).frame


def _run(out: Path, slow: dict[int, tuple[int, float]], **cc) -> tuple[dict, list, list]:
    """Every loop in a thread; ``slow``: node -> (frame, delay). Returns the errors by role,
    and the ``ctl/emitted`` and ``ctl/dropped`` messages in the order sent."""
    info = _info(POLICY, FRAMES)
    ctx = protocol.RunContext.from_info(info)
    hub, errors, threads = InprocHub(), {}, []
    spy = hub.transport("spy")
    spy.subscribe(ctx.ctl("emitted"))
    spy.subscribe(ctx.ctl("dropped"))

    def start(role, fn, *args, **kw):
        def body():
            try:
                fn(*args, **kw)
            except TransportError as exc:
                errors[role] = str(exc)

        threads.append(threading.Thread(target=body, daemon=True))
        threads[-1].start()

    from crn_hil.io.log.writer import RunLogWriter

    with RunLogWriter(out) as w:
        w.start(info)
        start("recorder", run_recorder, hub.transport("recorder"), w, ctx)
        start("emulator", run_emulator, hub.transport("emulator"), ctx,
              frame_timeout_s=cc.get("frame_timeout_s", 10.0))  # fmt: skip
        for m in range(ctx.nodes):
            t = hub.transport(f"n{m}")
            start(f"node/{m}", run_node, _Slow(t, *slow[m]) if m in slow else t, ctx, m)
        start("cc", run_coordinator, hub.transport("cc"), ctx, **cc)
        for th in threads:
            th.join(120)
    msgs = []
    while (msg := spy.recv(0)) is not None:
        msgs.append((msg.key.rsplit("/", 1)[1], json.loads(msg.payload)))
    return errors, [d for n, d in msgs if n == "emitted"], [d for n, d in msgs if n == "dropped"]


def test_a_late_node_costs_time_not_data(tmp_path):
    """Node 0's estimate of frame 3 leaves 0.6 s late (frame timeout 10 s), paced: the
    bytes are the in-process run's; frame 3 is held up by node 0 at least that long and
    ends past its deadline by at least that, less one frame time."""
    delay = HELD_S + 0.1
    errors, _, dropped = _run(tmp_path / "b.mcap", {0: (3, delay)}, realtime=True)
    assert errors == {} and dropped == []
    assert first_difference(_inproc_log(tmp_path / "a.mcap", POLICY), tmp_path / "b.mcap") is None
    rep = bus_report(tmp_path / "b.mcap")
    assert rep["missing"] == {} and rep["dropped"] == {}
    held = rep["held_up"]["3"]
    assert held["node"] == 0 and held["s"] >= delay
    late = {int(k): ms for k, ms in rep["deadline_misses_ms"].items()}
    frame_ms = _info(POLICY).scenario["radar"]["pri_s"] * 512 * 1e3
    assert late[3] >= delay * 1e3 - frame_ms and int(rep["late_frames"]) == len(late)


def test_a_node_silent_past_the_timeout_is_dropped_once(tmp_path):
    """Node 1's estimate of frame 5 leaves after the CC's frame timeout: the CC drops it
    in frame 5 (``silent``) and says so before frame 6's release, so the emulator never
    waits for it again; node 1 ends with an error that says so; its late estimate and
    anything after are not recorded; the frames before are the in-process run's."""
    timeout = 0.5
    out = tmp_path / "b.mcap"
    errors, emitted, dropped = _run(out, {1: (5, timeout + 0.5)}, frame_timeout_s=timeout)
    assert list(errors) == ["node/1"]
    assert "dropped this node from the run at frame 5" in errors["node/1"]
    assert dropped == [{"frame": 5, "node": 1, "reason": "silent"}]
    after = [e for e in emitted if e["frame"] > 5]
    assert len(after) == FRAMES - 6
    assert all(1 in e["dropped"] and e["waited_for"] != 1 for e in after)
    rep = bus_report(out)
    assert rep["missing"] == {"1": list(range(5, FRAMES))}
    assert rep["dropped"] == {"1": {"frame": 5, "reason": "silent"}}
    assert rep["held_up"]["5"]["node"] == 1 and rep["held_up"]["5"]["s"] >= timeout
    assert [k for k in rep["held_up"] if int(k) > 5] == []
    log = open_run_log(out)
    assert log.scan().complete and log.topic_stats[topics.estimate(1)].messages == 5
    diff = first_difference(_inproc_log(tmp_path / "a.mcap", POLICY), out)
    assert diff is not None and diff.frame == 5
    errors = [(e.log_time, e.name, e.message) for e in recorded_events(out) if e.level == ERROR]
    said = "dropped for the rest of the run (silent past the frame timeout)"
    went_on = ", the CC went on without its estimate"
    assert errors == [(topics.log_time_ns(log.scenario, 5), "node/1", f"frame 5: {said}{went_on}")]
    states = [json.loads(m.data)["node_state"] for m in log.messages([topics.SCALARS])]
    assert [s[1] == "dropped" for s in states] == [False] * 5 + [True] * (FRAMES - 5)


def test_the_bus_fields_parse_and_show():
    md = {
        "missing": '{"1": [4, 5, 6]}',
        "dropped": '{"1": {"frame": 4, "reason": "gone"}}',
        "held_up": '{"4": {"s": 6.02, "node": 1}}',
        "deadline_misses_ms": '{"4": 5931.6, "5": 5897.8, "9": 12.0}',
        "senders": "{}",
    }
    rep = parse_bus_report(md)
    assert rep["held_up"] == {"4": {"s": 6.02, "node": 1}}
    assert _link_lines(rep) == [
        "dropped: node 1 at frame 4 (its liveliness token went)",
        "held up: 1 frame: 4: 6.02 s (node 1)",
        "missed deadlines: 3 frames (4-5, 9), worst 5931.6 ms (frame 4); ms by frame: "
        "4: 5931.6, 5: 5897.8, 9: 12.0",
    ]
    assert parse_bus_report({})["dropped"] == {}  # a file from before these fields
    assert _ranges([0, 1, 2, 7, 9, 10]) == "0-2, 7, 9-10"


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("deadline_misses_ms", '{"4": NaN}'),
        ("deadline_misses_ms", '{"x": 1.0}'),
        ("held_up", '{"4": {"s": 1.0}}'),
        ("held_up", '{"4": {"s": -1, "node": 0}}'),
        ("dropped", '{"1": {"frame": "4", "reason": "gone"}}'),
        ("dropped", "[]"),
    ],
)
def test_a_bad_bus_field_is_one_clear_error(field, value):
    with pytest.raises(RecordingError, match=f"{field} must map"):
        parse_bus_report({field: value})
