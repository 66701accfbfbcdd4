"""``crn-hil record`` in distributed mode: start every process, host the hub, supervise.

The run is private to this user. It gets a new 0700 directory, and the hub (a Zenoh
router in this process) listens on a Unix socket there: no other user may connect. If
``listen`` names another endpoint (a TCP port), every session of the run must show the
run's password instead, a fresh random one kept in a 0600 file of that directory (never on
a command line), and the children are clients of the hub. By default the parent first
starts a multiprocessing forkserver (a freshly exec'd server that preloads the modules
and never opens a Zenoh session), then opens the hub, then has the server fork the
recorder, the emulator, M nodes and the coordinator; with ``start="subprocess"`` each is
a fresh ``python -m crn_hil.cli <role>`` instead. The children connect to the hub
(retrying until it is up) as Zenoh peers, each listening on a socket of its own in the
run directory: the hub introduces them (gossip) and they link directly. The recorder runs
at nice 10. The coordinator starts frame 0 when every process is ready
(``protocol.Presence``); the run ends when the recorder has acknowledged the drain and
exited.

Faults: a node that dies is left out (the run continues; the recording's ``crn-hil.bus``
metadata lists the frames without it); the recorder, the emulator or the coordinator
failing stops the whole group, and the error names the process at fault and keeps the
logs (``group.Failure``). Ctrl-C / SIGTERM: SIGTERM to every child (the recorder
finishes its file), SIGKILL after a grace period. Each child's lifeline
(``crn_hil.io.bus.lifeline``) ends it within a second of this process's death, SIGKILL
included.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from crn_hil.errors import TransportError
from crn_hil.io.bus.defaults import DEFAULT_FRAME_TIMEOUT_S
from crn_hil.io.bus.group import Failure, ProcessGroup, forkserver_running, keep_logs
from crn_hil.io.bus.roles import BusConf, RoleCall
from crn_hil.io.bus.security import OPEN, Credentials, write_run_auth_file
from crn_hil.io.bus.transport import ZenohTransport, unix_endpoint
from crn_hil.io.log import codec, topics
from crn_hil.io.log.codec import RunInfo

CHILD_CONNECT_TIMEOUT_S = 30.0  # children start before the hub; startup is slow on 2 cores
PEER_LISTEN_TCP = "tcp/127.0.0.1:0"  # a child's own endpoint next to a TCP hub: a free port
RECORDER_NICE = 10  # the recorder is off the lockstep path: it yields the CPU to it
MAX_SOCKET_PATH = 100  # sun_path holds 108 bytes
GROUP_EXIT_S = 10.0  # after the recorder's exit: for the others to leave on the shutdown


@dataclass
class DistributedResult:
    frames: int
    wall_s: float  # from starting the processes to the recorder's exit
    run_wall_s: float  # from the CC's start (every process ready) to the last frame done
    pids: dict[str, int]
    node_exits: dict[int, int] = field(default_factory=dict)  # nodes that died: exit code
    endpoint: str = ""
    startup_s: float = 0.0  # processes started -> the CC's start (start-up, readiness)
    drain_s: float = 0.0  # last frame fused -> recorder finished and exited


def _child_conf(hub: str, workdir: Path, role: str, peers: bool, creds: Credentials) -> BusConf:
    """Where child ``role`` connects (the hub), and as a peer its own endpoint: a socket in
    the private run directory next to a Unix-socket hub, a free loopback port next to a
    TCP one."""
    own = None
    if peers:
        sock = workdir / f"{role.replace('/', '-')}.sock"
        own = unix_endpoint(sock) if hub.startswith("unixsock-stream/") else PEER_LISTEN_TCP
    return BusConf(connect=hub, connect_timeout_s=CHILD_CONNECT_TIMEOUT_S, peer_listen=own,
                   creds=creds)  # fmt: skip


def _role_calls(
    info: RunInfo, info_path: Path, out: Path, conf: Callable[[str], BusConf],
    replay: Path | None, *, force: bool, chunk_size: int | None, compression: str,
    views_on: bool, realtime: bool, frame_timeout_s: float, serve_port: int | None,
) -> dict[str, RoleCall]:  # fmt: skip
    """Every process of the run, by role name, in the order they start (``conf(role)``:
    its session; the group adds each one's lifeline)."""
    run = {"run_id": info.run_id, "replay": replay}
    rec = {"info": info_path, "out": out, "replay": replay, "compression": compression,
           "force": force, "views_on": views_on, "serve_port": serve_port,
           "nice": RECORDER_NICE} | ({"chunk_size": chunk_size} if chunk_size else {})  # fmt: skip
    calls = {
        "recorder": RoleCall("recorder", conf("recorder"), rec),
        "emulator": RoleCall(
            "emulator", conf("emulator"), run | {"frame_timeout_s": frame_timeout_s}
        ),
    }
    for m in range(int(info.scenario["network"]["nodes"])):
        calls[f"node/{m}"] = RoleCall("node", conf(f"node/{m}"), {"node_id": m} | run)
    cc = {"frame_timeout_s": frame_timeout_s, "wait_for": ("hub",), "realtime": realtime}
    calls["cc"] = RoleCall("coordinator", conf("cc"), run | cc)
    return calls


def _run_dir() -> Path:
    """A new private (0700) directory for the run's sockets, secret and logs."""
    workdir = Path(tempfile.mkdtemp(prefix="crn-hil-run-"))
    if len(str(workdir)) + len("/node-999.sock") > MAX_SOCKET_PATH:
        shutil.rmtree(workdir, ignore_errors=True)
        raise TransportError(
            f"the run directory {workdir} is too long a path for a Unix socket; set TMPDIR "
            "to a shorter directory (e.g. /tmp)"
        )
    return workdir


def _hub_endpoint(listen: str | None, workdir: Path) -> str:
    if listen is None:
        return unix_endpoint(workdir / "hub.sock")
    if not listen.startswith(("tcp/", "unixsock-stream/")):
        raise TransportError(
            f"--listen {listen}: crn-hil record's hub listens on tcp/HOST:PORT or "
            "unixsock-stream/PATH (for TLS, start the processes with the role commands)"
        )
    return listen


def record_distributed(
    info: RunInfo,
    out: str | Path,
    *,
    force: bool = False,
    chunk_size: int | None = None,
    compression: str = "zstd",
    views_on: bool = True,
    realtime: bool = False,
    listen: str | None = None,
    frame_timeout_s: float = DEFAULT_FRAME_TIMEOUT_S,
    progress: Callable[[int], None] | None = None,
    on_started: Callable[[dict[str, int]], None] | None = None,
    start: str = "forkserver",
    serve_port: int | None = None,
    replay: str | Path | None = None,
    peers: bool = True,
) -> DistributedResult:
    """Run ``info``'s trial as separate processes over Zenoh and record it to ``out``.

    The run is private: by default every Zenoh link is a Unix socket in a new 0700
    directory, which no other user may enter. ``listen``: the hub's endpoint instead (e.g.
    ``tcp/127.0.0.1:PORT``); then every session must show the run's own password (a fresh
    random one, in a 0600 file of that directory) and the children are clients of the hub.
    ``replay``: a recording whose geometry every process uses and whose tape the emulator
    streams as its interference (``crn-hil replay --bus zenoh``). ``peers``: the children
    are Zenoh peers that link directly with each other (the hub only introduces them);
    False: clients whose every message goes through the hub."""
    workdir = _run_dir()
    try:
        endpoint = _hub_endpoint(listen, workdir)
        creds, peers = OPEN, peers
        if listen is not None:
            # an endpoint others may reach: every session shows the run's password, and
            # the children are clients (Zenoh's user/password check fails now and then
            # between peers that open links to each other at once: a run in 8 did not start)
            creds, peers = Credentials(auth_file=write_run_auth_file(workdir / "auth")), False
        info_path = workdir / "run_info.json"
        info_path.write_bytes(codec.encode(info))
        calls = _role_calls(
            info, info_path, Path(out).resolve(),
            lambda role: _child_conf(endpoint, workdir, role, peers, creds),
            Path(replay).resolve() if replay is not None else None, force=force,
            chunk_size=chunk_size, compression=compression, views_on=views_on,
            realtime=realtime, frame_timeout_s=frame_timeout_s, serve_port=serve_port,
        )  # fmt: skip
        t_spawn = time.monotonic()
        with ProcessGroup(workdir, start) as group, contextlib.ExitStack() as stack:
            if start == "forkserver":
                # the server is exec'd now and imports while the hub opens; children are
                # forked by the server (which never opens a session), not by this process
                forkserver_running()
                hub = stack.enter_context(ZenohTransport("hub", listen=endpoint, creds=creds))
            children = [group.spawn(role, call) for role, call in calls.items()]
            if start != "forkserver":  # fork+exec'd children first, then this session
                hub = stack.enter_context(ZenohTransport("hub", listen=endpoint, creds=creds))
            pids = {c.role: c.proc.pid for c in group.children}
            run = _Supervised(group, hub, children[0], info, Path(out))
            return run.supervise(pids, progress, on_started, t_spawn)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


class _Supervised:
    """The parent's side of a running group: progress from the hub, exits from the
    lifelines; a failure stops the group and names the process at fault."""

    def __init__(self, group: ProcessGroup, hub: ZenohTransport, rec, info: RunInfo, out: Path):
        self.group, self.hub, self.rec, self.info, self.out = group, hub, rec, info, out
        self.frames, self.t_first, self.t_last = 0, None, None
        self.node_exits: dict[int, int] = {}

    def _drain_hub(self, done_key: str, start_key: str, progress) -> None:
        msg = self.hub.recv(0.05)
        while msg is not None:
            if msg.key == start_key and self.t_first is None:
                self.t_first = time.monotonic()
                self.hub.unsubscribe(start_key)
            elif msg.key == done_key:
                self.frames = json.loads(msg.payload)["frame"] + 1
                self.t_last = time.monotonic()
                if progress is not None:
                    progress(1)
            msg = self.hub.recv(0)

    def _failed(self) -> bool:
        """Record the nodes that died (the run goes on without them); True if another
        process did."""
        failed = False
        for c in self.group.children:
            code = c.poll()
            if code is None or code == 0:
                continue
            if c.role.startswith("node/"):
                self.node_exits.setdefault(int(c.role.split("/")[1]), code)
            else:
                failed = True
        return failed

    def _stop(self) -> TransportError:
        failure = Failure(self.group.children, time.monotonic(),
                          {c.role for c in self.group.alive()})  # fmt: skip
        self.group.close()  # every child has reported (or was killed) after this
        kept = keep_logs(self.group.workdir, self.info.run_id)
        return TransportError(failure.message(self.frames, kept, self.out))

    def supervise(self, pids, progress, on_started, t0: float) -> DistributedResult:
        hub, info = self.hub, self.info
        done_key = topics.control_key(info.run_id, "frame_done")
        start_key = topics.control_key(info.run_id, "start")
        hub.subscribe(done_key)
        hub.subscribe(start_key)
        # frame 0 waits for this token: the hub's progress subscriber is up
        hub.declare_alive(topics.control_key(info.run_id, f"alive/{hub.zid}/hub"))
        if on_started is not None:
            on_started(pids)
        while True:
            self._drain_hub(done_key, start_key, progress)
            if self.rec.poll() == 0:
                break
            if self._failed():
                raise self._stop()
        t_end = time.monotonic()
        self.group.wait(GROUP_EXIT_S)  # the others exit on the coordinator's shutdown message
        wall = time.monotonic() - t0
        t_first, t_last = self.t_first, self.t_last
        run_wall = (t_last - t_first) if t_first is not None and t_last is not None else 0.0
        startup = (t_first - t0) if t_first is not None else 0.0
        drain = (t_end - t_last) if t_last is not None else 0.0
        return DistributedResult(
            self.frames, wall, run_wall, pids, self.node_exits, hub.endpoint, startup, drain
        )


__all__ = ["DistributedResult", "ProcessGroup", "record_distributed"]
