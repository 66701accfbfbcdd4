"""Trust on the bus: who may join a run, what a process takes from it, and how the process
group of ``crn-hil record`` lives and dies together.

* Foreign and malformed messages (the in-process transport: every loop, no sockets) are
  rejected, counted in the recording's ``crn-hil.bus`` metadata, and change nothing.
* Another local user (``runuser -u nobody``) cannot open a session with a run's hub, over
  its Unix socket or over a TCP port (the run's password); mutual TLS between role
  commands on 127.0.0.1 with certificates made here.
* The parent's death (SIGKILL), SIGTERM, a killed forkserver and a frozen emulator.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from proc_scan import descendants, unix_sockets
from test_distributed import _assert_gone, _info, _inproc_log, _KillAt, _run_inproc_loops

from crn_hil.errors import TransportError
from crn_hil.io.bus import validation
from crn_hil.io.bus.processes import record_distributed
from crn_hil.io.bus.protocol import RunContext
from crn_hil.io.bus.transport import InprocHub, free_port
from crn_hil.io.log import codec, topics
from crn_hil.io.log.diff import first_difference
from crn_hil.io.log.reader import bus_report, open_run_log

FRAMES = 15
HERE = Path(__file__).parent


@pytest.fixture(autouse=True)
def _no_leftovers():
    yield
    _assert_gone(descendants(os.getpid()))


# -- the sender and content check, without sockets ------------------------------------------
class _Owner:
    """Node 0's own transport, which also sends malformed messages on its own keys before
    each real one: garbage bytes and an estimate of node 7 on its estimate key, channel -1
    on its select key."""

    def __init__(self, t):
        self.t, self.sender_id, self.zid = t, t.sender_id, t.zid

    def __getattr__(self, name):
        return getattr(self.t, name)

    def publish(self, key, payload):
        if key.endswith("/node/0/estimate"):
            est = codec.decode("crn_hil.NodeEstimate", payload)
            self.t.publish(key, b"\x01\x02\x03")
            self.t.publish(key, codec.encode(dataclasses.replace(est, node=7)))
            self.t.publish(key, codec.encode(dataclasses.replace(est, range_m=float("nan"))))
        elif key.endswith("/ctl/node/0/select"):
            d = json.loads(payload)
            self.t.publish(key, json.dumps({"frame": d["frame"], "channel": -1}).encode())
            self.t.publish(key, b'{"frame": 1e999, "channel": 0}')  # an infinite frame
        self.t.publish(key, payload)


def test_foreign_and_malformed_messages_change_nothing(tmp_path, monkeypatch):
    """An intruder's session forges node 0's estimates, a shutdown, an early end of stream
    and bad selections the whole run long; node 0's own session sends malformed messages
    too. The recording has the in-process run's bytes, and its metadata counts them."""
    info = _info("h-etp")
    ctx = RunContext.from_info(info)
    hub, stop = InprocHub(), threading.Event()
    real = hub.transport
    good = codec.encode(ctx.run.node(0).process(_first_block(ctx)))
    forged = {
        ctx.key(topics.estimate(0)): good,
        ctx.ctl("shutdown"): b'{"acked": true}',
        ctx.ctl("eos"): b'{"frames": 1, "rejected": {}}',
        ctx.ctl("node/1/select"): b'{"frame": 0, "channel": -1}',
        ctx.ctl("frame_done"): b"\xff" * 3,
    }
    sent = []

    def intrude():
        t = real("intruder")
        while not stop.is_set():
            for key, payload in forged.items():
                t.publish(key, payload)
                sent.append(key)
            time.sleep(0.002)

    def transport(role):
        t = real(role)
        return _Owner(t) if role == "n0" else t

    monkeypatch.setattr(hub, "transport", transport)
    monkeypatch.setattr("test_distributed.InprocHub", lambda: hub)
    th = threading.Thread(target=intrude, daemon=True)
    th.start()
    try:
        _run_inproc_loops(info, tmp_path / "b.mcap")
    finally:
        stop.set()
        th.join(10)
    a = _inproc_log(tmp_path / "a.mcap", "h-etp")
    assert first_difference(a, tmp_path / "b.mcap") is None
    rep = bus_report(tmp_path / "b.mcap")
    rejected = json.loads(rep["rejected"])
    rec, cc = rejected["recorder"], rejected["cc"]
    assert rec["node/0/estimate"]["foreign"] > 0 and rec["ctl/shutdown"]["foreign"] > 0
    assert rec["node/0/estimate"]["malformed"] == 3 * FRAMES  # node 0's own bad estimates
    assert cc["node/0/estimate"]["malformed"] == 3 * FRAMES
    assert rec["ctl/eos"]["foreign"] > 0 and rec["ctl/frame_done"]["foreign"] > 0
    assert len(sent) > 0


def _first_block(ctx):
    emu = ctx.run.emulator(None)
    emu.first_truth()
    commands = [node.command(0, []) for node in ctx.run.nodes()]
    return emu.step(0, commands).output.blocks[0]


@pytest.mark.parametrize(
    ("name", "payload", "why"),
    [
        ("release", b'{"frame": 0, "feedback": [5]}', "invalid feedback"),
        ("release", b'{"frame": 0, "gates": [0, 0, 0], "feedback": []}', "fields"),
        ("select", b'{"frame": true, "channel": 0, "gate": 0, "pointing": 0.0}', "invalid frame"),
        ("select", b'{"frame": 0, "channel": NaN, "gate": 0, "pointing": 0.0}', "not JSON"),
        ("select", b'{"frame": 0, "channel": 0, "gate": 2000, "pointing": 0.0}', "invalid gate"),
        ("select", b'{"frame": 0, "channel": 0, "gate": 0, "pointing": "n"}', "invalid pointing"),
        ("select", b'{"frame": 0, "channel": 0}', "fields"),
        (
            "true_sinr",
            b'{"frame": 1, "shape": [3, 5], "sinr": ['
            + b"0.5, " * 14
            + b'0.5], "target_m": [0, 1e400]}',
            "invalid target_m",
        ),
        ("eos", b'{"frames": 1, "rejected": {}}', "invalid frames"),
        ("true_sinr", b"[" * 100000, "not JSON"),
        (
            "frame_done",
            b'{"frame": 0, "missing": [1, 1], "late_s": 0, "held_s": 0.1, "held_by": null, '
            b'"fused": [], "dropped": {}, "feedback": []}',
            "invalid missing",
        ),  # fmt: skip
        (
            "frame_done",
            b'{"frame": 0, "missing": [], "late_s": -1, "held_s": 0, "held_by": 7, '
            b'"fused": [], "dropped": {}, "feedback": []}',
            "invalid late_s, held_by",
        ),  # fmt: skip
        (
            "frame_done",
            b'{"frame": 0, "missing": [], "late_s": 0, "held_s": 0, "held_by": null, '
            b'"fused": [], "dropped": {"01": "gone", "2": "bored"}, "feedback": []}',
            "invalid dropped",
        ),  # fmt: skip
        (
            "emitted",
            b'{"frame": 0, "dropped": [], "gone": [], "waited_s": 1e999, "waited_for": 0}',
            "invalid waited_s",
        ),  # fmt: skip
        (
            "emitted",
            b'{"frame": 0, "dropped": [], "gone": [], "waited_s": 0, "waited_for": true}',
            "invalid waited_for",
        ),  # fmt: skip
        ("dropped", b'{"frame": 0, "node": 3, "reason": "bored"}', "invalid node, reason"),
    ],
)
def test_control_messages_are_checked_field_by_field(name, payload, why):
    ctx = RunContext.from_info(_info("random"))
    obj, reason = validation.check_control(name, payload, ctx)
    assert obj is None and why in reason


def test_every_control_message_of_a_run_passes():
    """What the loops send (one of each, as they build it) is accepted."""
    ctx = RunContext.from_info(_info("oracle"))
    m, n, k = ctx.nodes, ctx.scenario.channels.count, ctx.frames
    ok = {
        "start": {"frames": k},
        "release": {"frame": 0, "feedback": [0, 0, 2]},
        "select": {"frame": k - 1, "channel": n - 1, "gate": 1984, "pointing": -3.1},
        "emitted": {"frame": 3, "dropped": [1], "gone": [], "waited_s": 0.25, "waited_for": 2},
        "dropped": {"frame": 3, "node": 1, "reason": "silent"},
        "true_sinr": {"frame": 1, "shape": [m, n], "sinr": [0.5] * (m * n), "target_m": [1, 2.5]},
        "frame_done": {
            "frame": 0,
            "missing": [],
            "late_s": 0.012,
            "held_s": 1.5,
            "held_by": None,
            "fused": [0, 2],
            "dropped": {"1": "gone"},
            "feedback": [1],
        },  # fmt: skip
        "written": {"frames": k},
        "eos": {"frames": k, "rejected": {"node/0/estimate": {"foreign": 2}}},
        "ack": {"frames": k, "messages": 10},
        "shutdown": {"acked": True},
    }
    assert set(ok) == set(validation.CONTROL_FIELDS)
    for name, d in ok.items():
        obj, reason = validation.check_control(name, json.dumps(d).encode(), ctx)
        assert reason is None and obj == d, name


# -- another local user ---------------------------------------------------------------------
def _nobody_python() -> list[str]:
    """A command that runs Python with zenoh as the user nobody (skip if there is none)."""
    import zenoh

    if os.geteuid() != 0 or shutil.which("runuser") is None:
        pytest.skip("needs root and runuser to act as another local user")
    site = str(Path(zenoh.__file__).parent.parent)
    for python in ("/usr/bin/python3", sys.executable):
        cmd = ["runuser", "-u", "nobody", "--", "env", f"PYTHONPATH={site}", python]
        probe = subprocess.run([*cmd, "-c", "import zenoh"], capture_output=True, timeout=60)
        if probe.returncode == 0:
            return cmd
    pytest.skip("the user nobody cannot run a Python with zenoh here")


def _attack(cmd: list[str], endpoint: str, run_id: str) -> dict:
    out = subprocess.run(
        [*cmd, str(HERE / "bus_intruder.py"), endpoint, run_id], capture_output=True,
        text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.splitlines()[-1])


@pytest.mark.zenoh
@pytest.mark.parametrize("hub", ["unix", "tcp"])
def test_another_user_cannot_join_a_run(tmp_path, hub):
    """Mid-run, the user nobody tries to open a Zenoh session with the hub (over its Unix
    socket, or over its TCP port without the run's password) to read the run info and
    forge messages: no session opens, and the recording is the in-process one."""
    cmd = _nobody_python()
    info = _info("random", 60)
    listen = f"tcp/127.0.0.1:{free_port()}" if hub == "tcp" else None
    seen: dict = {}

    def progress(n):
        if "attack" not in seen:
            endpoint = listen or _hub_socket(seen["pids"])
            seen["attack"] = _attack(cmd, endpoint, info.run_id)

    out = tmp_path / "r.mcap"
    record_distributed(info, out, listen=listen, realtime=True, progress=progress,
                       on_started=lambda pids: seen.update(pids=pids))  # fmt: skip
    assert seen["attack"]["connected"] is False, seen["attack"]
    assert first_difference(_inproc_log(tmp_path / "a.mcap", "random", 60), out) is None


def _hub_socket(pids) -> str:
    (hub,) = {p for p in unix_sockets([os.getpid()]) if p.endswith("/hub.sock")}
    return f"unixsock-stream/{hub}"


# -- the process group lives and dies together ----------------------------------------------
def _record_cli(out: Path, frames: int = 400) -> subprocess.Popen:
    crn = str(Path(sys.executable).parent / "crn-hil")
    return subprocess.Popen(
        [crn, "record", "--scenario", "quick", "--frames", str(frames), "--policy", "random",
         "--realtime", "--out", str(out), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _wait_recording(proc: subprocess.Popen, out: Path) -> list[int]:
    """Once frames are being written (to ``out``'s ``.part`` until the file is finished):
    every process below ``proc`` (the forkserver too)."""
    part = out.with_name(out.name + ".part")
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if part.exists() and part.stat().st_size > 500_000:
            break
        time.sleep(0.1)
    assert proc.poll() is None
    return descendants(proc.pid, helpers=True)


@pytest.mark.zenoh
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["sigkill", "sigterm"])
def test_the_group_ends_with_its_parent(tmp_path, sig):
    """SIGKILL to ``crn-hil record``: every child reads end-of-file on its lifeline and
    stops (the recorder finishes its file). SIGTERM: forwarded; exit status 130."""
    out = tmp_path / "p.mcap"
    proc = _record_cli(out)
    try:
        everything = _wait_recording(proc, out)
        assert len(everything) >= 7  # 6 processes and the forkserver
        # a SIGKILLed parent cannot remove its run directory: the test does
        (run_dir,) = {Path(p).parent for p in unix_sockets([proc.pid]) if p.endswith("hub.sock")}
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    _assert_gone(everything)
    assert run_dir.exists() == (sig == signal.SIGKILL)
    shutil.rmtree(run_dir, ignore_errors=True)
    if sig == signal.SIGTERM:
        assert proc.returncode == 130 and "interrupted" in err
    log = open_run_log(out)
    assert log.scan().complete and bus_report(out)["interrupted"]
    assert 0 < log.topic_stats[topics.STATE].messages < 400


@pytest.mark.zenoh
def test_a_killed_forkserver_does_not_fail_the_run(tmp_path):
    from multiprocessing import forkserver

    kill = _KillAt("recorder", 10)

    def progress(n):
        kill.done += n
        if kill.done == 10:
            os.kill(forkserver._forkserver._forkserver_pid, signal.SIGKILL)

    out = tmp_path / "f.mcap"
    res = record_distributed(_info("random", 40), out, realtime=True, progress=progress)
    assert res.frames == 40 and open_run_log(out).scan().complete
    _assert_gone(res.pids.values())


@pytest.mark.zenoh
@pytest.mark.parametrize(
    ("role", "name", "reporter"),
    [
        ("emulator", "emulator", "coordinator: no IQ of frame"),
        ("cc", "coordinator", "the coordinator left the run"),
    ],  # fmt: skip
)
def test_a_frozen_process_is_named_and_the_logs_kept(tmp_path, role, name, reporter):
    """SIGSTOP to the emulator: the coordinator times out waiting for its IQ, then the
    recorder loses the coordinator. SIGSTOP to the coordinator: after Zenoh's lease the
    others lose it. Either way the error names the frozen process (not the recorder that
    exited first) and what its peer reported, and the logs are kept."""
    kill = _KillAt(role, 10, signal.SIGSTOP)
    out = tmp_path / "e.mcap"
    with pytest.raises(TransportError) as err:
        record_distributed(
            _info("random", 80), out, realtime=True, frame_timeout_s=1.0,
            progress=kill.progress, on_started=kill.started,
        )  # fmt: skip
    msg = str(err.value)
    assert msg.startswith(f"the {name} process (pid {kill.pids[role]}) stopped responding")
    # the recorder stopped by the group publishes its file; one that failed first keeps .part
    part = out.with_name(out.name + ".part")
    left = part if part.exists() else out
    assert reporter in msg and f"{left} holds the frames written so far (it is complete)" in msg
    kept = Path(msg.split("the logs are kept in ")[1].split(" ")[0])
    try:
        assert (kept / f"{role}.log").exists() and kept.stat().st_mode & 0o777 == 0o700
        assert sorted(p.name for p in kept.iterdir()) == sorted(
            f"{r.replace('/', '-')}.log" for r in kill.pids
        )
    finally:
        shutil.rmtree(kept)
    _assert_gone(kill.pids.values())
    assert open_run_log(left).scan().complete and part.exists() != out.exists()


# -- across machines: the role commands with mutual TLS or a password -------------------------
def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def _make_pki(d: Path, name: str) -> dict[str, Path]:
    """A CA and one certificate it signs, for 127.0.0.1 (server and client use)."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make the test certificates")
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    _openssl("req", "-x509", *ec, "-keyout", f"{name}-ca.key", "-out", f"{name}-ca.pem",
             "-days", "1", "-subj", f"/CN={name} test CA", cwd=d)  # fmt: skip
    _openssl("req", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj",
             f"/CN={name}", cwd=d)  # fmt: skip
    (d / f"{name}.ext").write_text(
        "subjectAltName=IP:127.0.0.1\nextendedKeyUsage=serverAuth,clientAuth\n"
    )
    _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{name}-ca.pem", "-CAkey",
             f"{name}-ca.key", "-CAcreateserial", "-out", f"{name}.pem", "-days", "1",
             "-extfile", f"{name}.ext", cwd=d)  # fmt: skip
    (d / f"{name}.key").chmod(0o600)
    return {"ca": d / f"{name}-ca.pem", "cert": d / f"{name}.pem", "key": d / f"{name}.key"}


def _role(args: list[str], log: Path) -> subprocess.Popen:
    with open(log, "wb") as f:
        return subprocess.Popen([sys.executable, "-m", "crn_hil.cli", *args], stdout=f,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)  # fmt: skip


@pytest.mark.zenoh
@pytest.mark.slow
@pytest.mark.parametrize("auth", ["tls", "password"])
def test_role_commands_authenticate_each_other(tmp_path, auth):
    """A hub and every role started by hand on 127.0.0.1: with mutual TLS (as peers linking
    directly, each with a certificate of the run's CA) or with a password file (as clients
    of the hub), the run gives the in-process bytes; a process with a certificate of
    another CA, or a wrong password, cannot join (one error line, exit 2)."""
    port, run = free_port(), "sec"
    if auth == "tls":
        pki = _make_pki(tmp_path, "run")
        creds = ["--tls-ca", str(pki["ca"]), "--tls-cert", str(pki["cert"]),
                 "--tls-key", str(pki["key"])]  # fmt: skip
        evil = _make_pki(tmp_path, "evil")
        bad = ["--tls-ca", str(pki["ca"]), "--tls-cert", str(evil["cert"]),
               "--tls-key", str(evil["key"])]  # fmt: skip
        hub_ep, peer = f"tls/127.0.0.1:{port}", ["--peer-listen", "tls/127.0.0.1:0"]
    else:
        (tmp_path / "auth").write_text("node:s3cret-1\nother:s3cret-2\n")
        (tmp_path / "wrong").write_text("node:guess\n")
        for f in ("auth", "wrong"):
            (tmp_path / f).chmod(0o600)
        creds, bad = (
            ["--auth-file", str(tmp_path / "auth")],
            ["--auth-file", str(tmp_path / "wrong")],
        )
        hub_ep, peer = f"tcp/127.0.0.1:{port}", []
    conn = ["--connect", hub_ep, "--connect-timeout", "30", *peer, *creds]
    out = tmp_path / "r.mcap"
    procs = [_role(["hub", "--listen", hub_ep, *creds], tmp_path / "hub.log")]
    try:
        procs.append(_role(["recorder", "--scenario", "quick", "--frames", str(FRAMES),
                            "--policy", "random", "--seed", "4", "--run", run,
                            "--out", str(out), *conn], tmp_path / "recorder.log"))  # fmt: skip
        procs.append(_role(["emulator", "--run", run, *conn], tmp_path / "emulator.log"))
        procs += [_role(["node", "--id", str(m), "--run", run, *conn], tmp_path / f"n{m}.log")
                  for m in range(3)]  # fmt: skip
        cc = _role(["coordinator", "--run", run, *conn], tmp_path / "cc.log")
        intruder = subprocess.run(
            [sys.executable, "-m", "crn_hil.cli", "node", "--id", "0", "--run", run,
             "--connect", hub_ep, "--connect-timeout", "3", *bad],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert cc.wait(180) == 0, (tmp_path / "cc.log").read_text()
        assert procs[1].wait(60) == 0, (tmp_path / "recorder.log").read_text()
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(30)
    lines = [ln for ln in intruder.stderr.splitlines() if ln.strip()]
    assert intruder.returncode == 2 and len(lines) == 1, intruder.stderr
    assert lines[0].startswith(f"error: cannot reach the Zenoh hub at {hub_ep}")
    assert first_difference(_inproc_log(tmp_path / "a.mcap", "random"), out) is None


def test_bad_credentials_are_one_line_errors(tmp_path):
    """A password file others can read, half of the TLS options, TLS with a plain endpoint,
    a password with --peer-listen: one ``error:`` line each, exit 2, before any session."""
    from click.testing import CliRunner

    from crn_hil.cli.main import cli

    open_file = tmp_path / "auth"
    open_file.write_text("me:pw\n")
    open_file.chmod(0o644)
    mine = tmp_path / "mine"
    mine.write_text("me:pw\n")
    mine.chmod(0o600)
    (tmp_path / "ca.pem").write_text("")
    node = ["node", "--id", "0", "--run", "r", "--connect", "tcp/127.0.0.1:1"]
    cases = {
        "open to other users": [*node, "--auth-file", str(open_file)],
        "--tls-cert, --tls-key missing": [*node, "--tls-ca", str(tmp_path / "ca.pem")],
        "every endpoint must be tls/": [
            *node,
            "--tls-ca",
            "a",
            "--tls-cert",
            "b",
            "--tls-key",
            "c",
        ],  # fmt: skip
        "does not go with --peer-listen": [
            *node,
            "--auth-file",
            str(mine),
            "--peer-listen",
            "tcp/127.0.0.1:0",
        ],  # fmt: skip
    }
    for why, args in cases.items():
        res = CliRunner().invoke(cli, args)
        lines = [ln for ln in res.output.splitlines() if ln.strip()]
        assert res.exit_code == 2 and len(lines) == 1, (why, res.output)
        assert lines[0].startswith("error: ") and why in lines[0], (why, lines[0])
