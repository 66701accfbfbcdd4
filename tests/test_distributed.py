"""The distributed network: processes over Zenoh give the in-process bytes; faults.

Every run here is the quick profile, 15-90 frames, on loopback; each test checks that
none of the processes it started is left running.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from foxglove_ws import advertised_topics
from log_events import recorded_events
from proc_scan import descendants, tcp_sockets, unix_sockets

from crn_hil.errors import TransportError
from crn_hil.files import part_path
from crn_hil.io.bus import protocol
from crn_hil.io.bus.coordinator import run_coordinator
from crn_hil.io.bus.emulator import run_emulator
from crn_hil.io.bus.node import run_node
from crn_hil.io.bus.processes import record_distributed
from crn_hil.io.bus.recorder import run_recorder
from crn_hil.io.bus.transport import InprocHub, free_port, key_matches, session_config
from crn_hil.io.log import topics
from crn_hil.io.log.diff import first_difference
from crn_hil.io.log.events import DROP_REASONS, ERROR
from crn_hil.io.log.frame_writer import FrameLogger
from crn_hil.io.log.reader import bus_report, open_run_log
from crn_hil.io.log.recover import recover
from crn_hil.io.log.run_info import make_run_info
from crn_hil.io.log.writer import RunLogWriter
from crn_hil.policies import policy_ids, resolve_params
from crn_hil.rf.geometry import make_geometry
from crn_hil.run.engine import run_trial
from crn_hil.scenario_files import load_scenario

SEED = 4
FRAMES = 15
LONG_FRAMES = 90


def _scenario(frames: int = FRAMES):
    return load_scenario("quick").with_frames(frames)


def _info(policy: str, frames: int = FRAMES, params: dict | None = None):
    return make_run_info(
        _scenario(frames), SEED, policy, resolve_params(policy, params), mode="distributed"
    )


def _inproc_log(path: Path, policy: str, frames: int = FRAMES, params: dict | None = None) -> Path:
    s = _scenario(frames)
    params = resolve_params(policy, params)
    with RunLogWriter(path) as w:
        w.start(make_run_info(s, SEED, policy, params))
        run_trial(
            s, policy, SEED, params=params, observer=FrameLogger(w, s, make_geometry(s, SEED))
        )
    return path


def _alive(pid: int) -> bool:
    """True if ``pid`` is a live (non-zombie) process (a /proc scan, no psutil)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _assert_gone(pids, within_s: float = 10.0) -> None:
    deadline = time.monotonic() + within_s
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    left = [p for p in pids if _alive(p)]
    assert not left, f"processes left running: {left}"


def _our_children() -> list[int]:
    return descendants(os.getpid())


@pytest.fixture(autouse=True)
def _no_leftovers():
    yield
    _assert_gone(_our_children())


# -- without Zenoh: the same loops over the in-process transport --------------------------
def test_key_matching_like_zenoh():
    assert key_matches("crn/r/**", "crn/r/node/3/iq")
    assert key_matches("crn/r/ctl/node/*/select", "crn/r/ctl/node/12/select")
    assert not key_matches("crn/r/ctl/node/*/select", "crn/r/ctl/node/1/2/select")
    assert not key_matches("crn/r/cc/state", "crn/r/cc/state/x")


def _run_inproc_loops(info, out: Path, cc_transport=None) -> None:
    """Every loop in a thread of this process over the in-process transport."""
    ctx = protocol.RunContext.from_info(info)
    hub, errors = InprocHub(), []

    def start(fn, *args):
        def body():
            try:
                fn(*args)
            except Exception as exc:  # reported below
                errors.append(exc)

        th = threading.Thread(target=body, daemon=True)
        th.start()
        return th

    with RunLogWriter(out) as w:
        w.start(info)
        threads = [start(run_recorder, hub.transport("recorder"), w, ctx)]
        threads.append(start(run_emulator, hub.transport("emulator"), ctx))
        threads += [start(run_node, hub.transport(f"n{m}"), ctx, m) for m in range(3)]
        cc = hub.transport("cc")
        threads.append(
            start(run_coordinator, cc if cc_transport is None else cc_transport(cc), ctx)
        )
        for th in threads:
            th.join(120)
    assert not errors


def test_actor_loops_over_inproc_transport_match_run_trial(tmp_path):
    policy = "h-etp"
    a = _inproc_log(tmp_path / "a.mcap", policy)
    _run_inproc_loops(_info(policy), tmp_path / "b.mcap")
    assert first_difference(a, tmp_path / "b.mcap") is None


def test_a_slow_recorder_holds_the_coordinator_back(tmp_path, monkeypatch):
    """The CC releases no frame more than MAX_BACKLOG_FRAMES ahead of what the recorder
    reported written, so a slow recorder bounds its queue instead of growing it."""
    from crn_hil.io.bus import coordinator as bus_coordinator
    from crn_hil.io.bus import recorder as bus_recorder

    monkeypatch.setattr(bus_coordinator, "MAX_BACKLOG_FRAMES", 2)
    monkeypatch.setattr(bus_recorder, "WRITTEN_EVERY", 1)
    slow_write = bus_recorder.BusRecorder._write

    def write(self, k, f):
        time.sleep(0.03)
        slow_write(self, k, f)

    monkeypatch.setattr(bus_recorder.BusRecorder, "_write", write)
    ahead: list[int] = []  # frame released - frames written, at each release

    class Watch:
        def __init__(self, t):
            self.t, self.written = t, 0
            self.sender_id = t.sender_id

        def __getattr__(self, name):
            return getattr(self.t, name)

        def recv(self, timeout_s):
            msg = self.t.recv(timeout_s)
            if msg is not None and msg.key.endswith("/ctl/written"):
                self.written = json.loads(msg.payload)["frames"]
            return msg

        def publish(self, key, payload):
            if key.endswith("/ctl/release"):
                ahead.append(json.loads(payload)["frame"] - self.written)
            self.t.publish(key, payload)

    a = _inproc_log(tmp_path / "a.mcap", "random")
    _run_inproc_loops(_info("random"), tmp_path / "b.mcap", Watch)
    assert first_difference(a, tmp_path / "b.mcap") is None
    assert len(ahead) == FRAMES and max(ahead) == 2  # held back (else it runs far ahead)


def test_coordinator_names_the_processes_that_never_came_up():
    ctx = protocol.RunContext.from_info(_info("random"))
    hub, done = InprocHub(), threading.Event()
    emu = threading.Thread(
        target=lambda: pytest.raises(
            TransportError, run_emulator, hub.transport("emu"), ctx, done.is_set
        ),
        daemon=True,
    )
    emu.start()
    try:
        with pytest.raises(TransportError, match="not up after 0.5 s") as err:
            run_coordinator(hub.transport("cc"), ctx, startup_timeout_s=0.5)
    finally:
        done.set()
        emu.join(10)
    assert "node/0, node/1, node/2, recorder not up" in str(err.value)  # not the emulator


def test_zenoh_config_is_loopback_and_quiet():
    import json

    ep = f"tcp/127.0.0.1:{free_port()}"
    peer_ep = "tcp/127.0.0.1:0"
    configs = {
        "router": session_config("router", ep),
        "client": session_config("client", ep),
        "peer": session_config("peer", ep, peer_listen=peer_ep),
    }
    for c in configs.values():
        assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    # gossip travels only over existing links: on for the hub and its peers, off for clients
    gossip = {m: json.loads(c.get_json("scouting/gossip/enabled")) for m, c in configs.items()}
    assert gossip == {"router": True, "client": False, "peer": True}
    listen = {m: json.loads(c.get_json("listen/endpoints")) for m, c in configs.items()}
    assert listen == {"router": [ep], "client": [], "peer": [peer_ep]}
    with pytest.raises(TransportError, match="listen endpoint"):
        session_config("peer", ep)


# -- over Zenoh, separate processes -----------------------------------------------------------
@pytest.mark.zenoh
@pytest.mark.parametrize("policy", policy_ids())
def test_distributed_record_is_the_inprocess_record(tmp_path, policy):
    """Every message (estimates, states, feedback, IQ, tape, truth, metrics, views) has the
    same bytes, in the same order, as the in-process recording of that run. Long enough
    (90 frames, the ETC family committing after 2 epochs) that its post-commit messages
    cross the bus."""
    frames = LONG_FRAMES
    params = {"max_epochs": 2} if "max_epochs" in resolve_params(policy, None) else None
    a = _inproc_log(tmp_path / "inproc.mcap", policy, frames, params)
    b = tmp_path / "zenoh.mcap"
    res = record_distributed(_info(policy, frames, params), b)
    assert res.frames == frames and res.endpoint.startswith("unixsock-stream//")
    assert first_difference(a, b) is None  # the events and views included
    log = open_run_log(b)
    assert log.info.mode == "distributed" and log.scan().complete
    layout = open_run_log(a).metadata_record("foxglove.layout")
    assert layout is not None and log.metadata_record("foxglove.layout") == layout
    if policy in ("c-etp", "h-etp"):  # per-frame feedback after the commit went over the bus
        late = [
            m
            for topic, _, m in log.decoded()
            if topic.startswith("/cc/feedback/") and m.frame >= 80
        ]
        assert late, "no post-commit feedback crossed the bus"
    rep = bus_report(b)
    assert rep["frames_recorded"] == str(frames) and rep["missing"] == {}
    _assert_gone(res.pids.values())
    if policy == "random":  # process isolation, checked once
        _check_isolation(res.pids, rep["senders"])


def _during_run(tmp_path, **kwargs) -> dict[str, list]:
    """The TCP and named Unix sockets of every process of a run (this one, the hub,
    included), read mid-run."""
    seen: dict[str, list] = {}

    def started(pids):
        seen["pids"] = [os.getpid(), *pids.values()]

    def progress(n):
        if "tcp" not in seen:
            seen["tcp"] = tcp_sockets(seen["pids"])
            seen["unix"] = [p for p in unix_sockets(seen["pids"]) if p]
            seen["dirs"] = [(d, os.stat(d)) for d in {str(Path(p).parent) for p in seen["unix"]}]

    record_distributed(
        _info("random"), tmp_path / "l.mcap", on_started=started, progress=progress, **kwargs
    )
    return seen


@pytest.mark.zenoh
def test_a_run_listens_only_in_its_private_directory(tmp_path):
    """Mid-run, no process of the group has a TCP socket: every link is a Unix socket in
    one directory that only this user may enter (the hub's and each peer's own)."""
    seen = _during_run(tmp_path)
    assert seen["tcp"] == []
    assert len(set(seen["unix"])) >= 1 + 3 + 3  # the hub and 6 peers listen
    ((d, st),) = seen["dirs"]
    assert st.st_mode & 0o777 == 0o700 and st.st_uid == os.getuid()
    assert not Path(d).exists()  # removed after the run


@pytest.mark.zenoh
def test_every_socket_of_a_tcp_run_is_on_loopback(tmp_path):
    """With a TCP hub (``--listen tcp/127.0.0.1:PORT``) the children are clients of the hub:
    only the hub listens, on 127.0.0.1, and every link joins two loopback addresses."""
    seen = _during_run(tmp_path, listen=f"tcp/127.0.0.1:{free_port()}")
    socks = seen["tcp"]
    listening = [s for s in socks if s[2] == "0A"]
    assert len(listening) == 1 and len(socks) >= 1 + 6  # the hub, a link per child
    for local, remote, state in socks:
        assert local.startswith("0100007F:"), (local, remote, state)
        if state != "0A":
            assert remote.startswith("0100007F:"), (local, remote, state)


@pytest.mark.zenoh
def test_processes_started_by_exec_give_the_same_bytes(tmp_path):
    """The same with every process a fresh ``python -m crn_hil.cli ...`` (no forkserver)."""
    a = _inproc_log(tmp_path / "inproc.mcap", "h-etp")
    b = tmp_path / "exec.mcap"
    res = record_distributed(_info("h-etp"), b, start="subprocess")
    assert first_difference(a, b) is None
    _check_isolation(res.pids, bus_report(b)["senders"])
    _assert_gone(res.pids.values())


def _check_isolation(pids: dict[str, int], senders: dict[str, list[str]]) -> None:
    node_pids = [pids[f"node/{m}"] for m in range(3)]
    assert len(set(pids.values())) == len(pids) and os.getpid() not in pids.values()
    zids = set()
    for m, pid in enumerate(node_pids):
        (who,) = senders[topics.estimate(m)]  # exactly one publisher: node m's process
        assert who.startswith(f"node/{m}|pid={pid}|zid=")
        zids.add(who.rsplit("zid=", 1)[1])
        (iq_from,) = senders[topics.iq(m)]
        assert iq_from.startswith(f"emulator|pid={pids['emulator']}|")
    assert len(zids) == 3  # three Zenoh sessions: no shared memory but the bus
    (cc_from,) = senders[topics.STATE]
    assert cc_from.startswith(f"cc|pid={pids['cc']}|")


class _KillAt:
    """Send ``sig`` (default SIGKILL) to the ``role`` process once ``frame`` frames are done."""

    def __init__(self, role: str, frame: int, sig: int = signal.SIGKILL):
        self.role, self.frame, self.sig, self.done, self.pid = role, frame, sig, 0, None
        self.pids: dict[str, int] = {}

    def started(self, pids):
        self.pids = dict(pids)

    def progress(self, n):
        self.done += n
        if self.done == self.frame and self.pid is None:
            self.pid = self.pids[self.role]
            os.kill(self.pid, self.sig)


@pytest.mark.zenoh
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP], ids=["killed", "frozen"])
def test_node_lost_mid_run_the_run_continues_without_it(tmp_path, sig):
    """Killed: its liveliness token goes at once. Frozen (SIGSTOP): the per-frame timeout
    drops it. Either way the run goes on (by design) and the log lists the frames without it."""
    frames, kill = 40, _KillAt("node/1", 10, sig)
    out = tmp_path / "k.mcap"
    res = record_distributed(
        _info("random", frames), out, realtime=True, progress=kill.progress,
        on_started=kill.started, frame_timeout_s=1.0,
    )  # fmt: skip
    assert kill.pid is not None
    assert res.node_exits == ({1: -signal.SIGKILL} if sig == signal.SIGKILL else {})
    assert res.frames == frames
    log = open_run_log(out)
    assert log.scan().complete
    missing = bus_report(out)["missing"]
    assert list(missing) == ["1"]
    lost = missing["1"]
    assert lost == list(range(lost[0], frames)) and lost[0] >= 10
    why = "gone" if sig == signal.SIGKILL else "silent"
    assert bus_report(out)["dropped"] == {"1": {"frame": lost[0], "reason": why}}
    errors = [(e.name, e.message) for e in recorded_events(out) if e.level == ERROR]
    said = f"dropped for the rest of the run ({DROP_REASONS[why]})"
    assert errors == [("node/1", f"frame {lost[0]}: {said}, the CC went on without its estimate")]
    st = log.topic_stats
    assert st[topics.estimate(1)].messages == lost[0]
    assert st[topics.estimate(0)].messages == st[topics.estimate(2)].messages == frames
    assert st[topics.STATE].messages == st[topics.METRICS].messages == frames
    _assert_gone(res.pids.values())


@pytest.mark.zenoh
def test_recorder_killed_stops_the_group_and_the_file_is_recoverable(tmp_path):
    kill = _KillAt("recorder", 20)
    out = tmp_path / "r.mcap"
    with pytest.raises(TransportError, match="recorder"):
        record_distributed(
            _info("random", 80), out, realtime=True, chunk_size=32 * 1024,
            progress=kill.progress, on_started=kill.started,
        )  # fmt: skip
    _assert_gone(kill.pids.values())
    assert not out.exists()  # a killed recorder leaves its file under the .part name
    integ = open_run_log(part_path(out)).scan()
    assert not integ.complete and integ.messages > 0
    fixed = tmp_path / "fixed.mcap"
    recover(part_path(out), fixed)
    back = open_run_log(fixed).scan()
    assert back.complete and back.messages == integ.messages


@pytest.mark.zenoh
def test_unreachable_hub_is_a_one_line_error():
    port = free_port()  # nothing listens there
    proc = subprocess.run(
        [sys.executable, "-m", "crn_hil.cli", "node", "--id", "0", "--run", "nohub",
         "--connect", f"tcp/127.0.0.1:{port}", "--connect-timeout", "1.5"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2
    assert len(lines) == 1 and lines[0].startswith("error: cannot reach the Zenoh hub")
    assert f"tcp/127.0.0.1:{port}" in lines[0]


@pytest.mark.zenoh
def test_ctrl_c_stops_every_process_and_leaves_a_valid_file(tmp_path):
    out = tmp_path / "c.mcap"
    crn = str(Path(sys.executable).parent / "crn-hil")
    proc = subprocess.Popen(
        [crn, "record", "--scenario", "quick", "--frames", "400", "--policy", "random",
         "--realtime", "--out", str(out), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            part = part_path(out)  # where the file is until the recorder finishes it
            if part.exists() and part.stat().st_size > 1_000_000:  # frames are being recorded
                break
            time.sleep(0.1)
        children = descendants(proc.pid)
        assert proc.poll() is None and len(children) == 6
        everything = descendants(proc.pid, helpers=True)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130 and "interrupted" in err
    _assert_gone(everything)  # the 6 processes and the forkserver
    log = open_run_log(out)
    integ = log.scan()
    assert integ.complete  # the recorder finished its file on SIGTERM
    assert 0 < log.topic_stats[topics.STATE].messages < 400
    assert bus_report(out)["interrupted"]


@pytest.mark.zenoh
def test_serve_shows_the_recorded_topics_live(tmp_path):
    port, out, seen = free_port(), tmp_path / "s.mcap", {}
    want = {topics.STATE, topics.estimate(0), topics.TAPE, topics.SCENE}

    def progress(n):
        if "topics" not in seen:  # the run is live: connect once, from this thread
            seen["topics"] = advertised_topics(port, want)

    record_distributed(_info("random", 150), out, realtime=True, serve_port=port, progress=progress)
    assert want <= seen["topics"]
    assert open_run_log(out).scan().complete


@pytest.mark.zenoh
def test_record_cli_distributed_summary_equals_inproc(tmp_path):
    from click.testing import CliRunner

    from crn_hil.cli.main import cli

    args = ["record", "--scenario", "quick", "--frames", "12", "--policy", "c-etp", "--seed", "2",
            "--quiet"]  # fmt: skip
    out = {}
    for mode in ("distributed", "inproc"):
        extra = ["--inproc"] if mode == "inproc" else []
        summ = tmp_path / f"{mode}.json"
        res = CliRunner().invoke(
            cli, [*args, *extra, "--out", str(tmp_path / f"{mode}.mcap"), "--summary-json", summ]
        )
        assert res.exit_code == 0, res.output
        out[mode] = (res.output, summ.read_text())
    assert "over Zenoh (6 processes, hub unixsock-stream//" in out["distributed"][0]
    assert out["distributed"][1] == out["inproc"][1]
    assert first_difference(tmp_path / "inproc.mcap", tmp_path / "distributed.mcap") is None
