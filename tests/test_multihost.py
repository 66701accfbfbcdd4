"""A distributed run across hosts: network namespaces joined by a bridge, mutual TLS, link cuts.

Three host namespaces (``netns_hosts``): ``a`` runs the hub and the recorder, ``b`` the
coordinator and the emulator, ``c`` the three nodes, each node on an address and a link
of its own. Every role is started with its documented command, ``ip netns exec NS crn-hil
ROLE ...``, on its namespace's own address, over mutual TLS with certificates made here
(one per host, naming the host's addresses). The nodes are clients of the hub (one link
each, to the hub); the others are peers that also link directly with each other.

* A short cut (node 1's link down for 2 s, less than its ``--lease`` and the
  ``--frame-timeout``): the lockstep waits and resumes; the recording equals the
  in-process run's, and the ``crn-hil.bus`` metadata tells which frame was held up, for
  how long and by which node, and (``--realtime``) every frame that missed its deadline.
  Mid-run, every TCP socket of every process is on its own namespace's address, and no
  process has a UDP socket.
* A permanent cut: past the node's lease the hub closes its link, its token goes and the
  coordinator drops it; the run goes on to the end without it (a complete file, every frame
  before the drop equal to the in-process run's), and the cut-off node ends with one
  ``error:`` line once the hub's lease runs out on its side.
"""

from __future__ import annotations

import atexit
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import test_distributed as dist
from log_events import recorded_events
from netns_hosts import ADDRESSES, Hosts, cannot_make_namespaces, sweep_stale
from proc_scan import inet_sockets

from crn_hil.io.log import topics
from crn_hil.io.log.diff import first_difference
from crn_hil.io.log.events import ERROR
from crn_hil.io.log.reader import bus_report, open_run_log

HERE = Path(__file__).parent
CRN_HIL = Path(sys.executable).with_name("crn-hil")
POLICY = "h-etp"  # feedback to every node: every kind of message crosses the node links
PORT = 7447
LEASE_S = 6.0  # the nodes' and the hub's: longer than the short cut and its TCP resends
CUT_S = 2.0
CUT_AT = 10  # the link goes down once this many frames are done


@pytest.fixture(scope="module")
def hosts():
    why = cannot_make_namespaces()
    if why is not None:
        pytest.skip(why)
    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make the test certificates")
    sweep_stale()
    links_before = _host_links()
    h = Hosts()
    atexit.register(h.close)  # also if the module's teardown never runs
    try:
        yield h.create()
    finally:
        h.close()
        atexit.unregister(h.close)
        assert h.left() == [] and _host_links() == links_before


def _host_links() -> set[str]:
    """The names of this (the test's own) namespace's network interfaces."""
    out = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True).stdout
    return {ln.split(":")[1].strip() for ln in out.splitlines() if ln.strip()}


def _make_certs(d: Path) -> dict[str, list[str]]:
    """One CA; one certificate per host naming its addresses. host -> its --tls-* options."""

    def openssl(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True, timeout=60)

    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "1",
            "-subj", "/CN=crn-hil run CA")  # fmt: skip
    out = {}
    for host, addrs in ADDRESSES.items():
        openssl("req", *ec, "-keyout", f"{host}.key", "-out", f"{host}.csr", "-subj",
                f"/CN=host-{host}")  # fmt: skip
        san = ",".join(f"IP:{a}" for a in addrs)
        (d / f"{host}.ext").write_text(
            f"subjectAltName={san}\nextendedKeyUsage=serverAuth,clientAuth\n"
        )
        openssl("x509", "-req", "-in", f"{host}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
                "-CAcreateserial", "-out", f"{host}.pem", "-days", "1", "-extfile",
                f"{host}.ext")  # fmt: skip
        (d / f"{host}.key").chmod(0o600)
        out[host] = ["--tls-ca", str(d / "ca.pem"), "--tls-cert", str(d / f"{host}.pem"),
                     "--tls-key", str(d / f"{host}.key")]  # fmt: skip
    return out


class Watch:
    """The run's progress as ``bus_watch.py`` prints it in host ``a`` (read on a thread)."""

    def __init__(self, proc: subprocess.Popen):
        self.proc, self.lines, self.cond = proc, [], threading.Condition()
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self.cond:
                self.lines.append(line.strip())
                self.cond.notify_all()

    def close(self) -> None:
        """After the watcher has ended: its output read to the end, the pipe closed."""
        self.reader.join(10)
        self.proc.stdout.close()

    def wait(self, pred, timeout_s: float) -> str:
        """The first line that satisfies ``pred``, waiting up to ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while True:
                hit = next((ln for ln in self.lines if pred(ln)), None)
                if hit is not None:
                    return hit
                left = deadline - time.monotonic()
                assert left > 0, f"not seen within {timeout_s} s; the watcher saw {self.lines}"
                self.cond.wait(left)

    def frame(self, k: int, timeout_s: float = 120) -> float:
        """When frame ``k`` was done (the watcher's monotonic clock, the same as ours)."""
        line = self.wait(lambda ln: ln.startswith(f"frame {k} "), timeout_s)
        return float(line.split("t=")[1].split()[0])


@dataclass(frozen=True)
class Commands:
    """The command line of every process of a run: ``a`` and ``b`` are the addresses of
    hosts a and b, ``nodes`` the nodes' own; ``tls`` the --tls-* options of each host."""

    a: str
    b: str
    nodes: list[str]
    tls: dict[str, list[str]]
    out: str
    exe: str = "crn-hil"
    run: str = "mh"

    @property
    def hub(self) -> str:
        return f"tls/{self.a}:{PORT}"

    def _peer(self, host: str, own: str, args: list[str]) -> list[str]:
        conn = ["--connect", self.hub, "--peer-listen", f"tls/{own}:0"]
        return [self.exe, *args, *conn, *self.tls[host]]

    def argv(self, frames: int, cc: list[str]) -> dict[str, tuple[str, list[str]]]:
        """name -> (host, command line), in the order they start (the coordinator last);
        ``cc``: the coordinator's own options."""
        lease = ["--lease", f"{LEASE_S:g}"]
        out = {"hub": ("a", [self.exe, "hub", "--listen", self.hub, *lease, *self.tls["a"]])}
        out["recorder"] = ("a", self._peer("a", self.a, [
            "recorder", "--scenario", "quick", "--frames", str(frames), "--policy", POLICY,
            "--seed", str(dist.SEED), "--run", self.run, "--out", self.out]))  # fmt: skip
        out["emulator"] = ("b", self._peer("b", self.b, ["emulator", "--run", self.run]))
        for m, addr in enumerate(self.nodes):
            out[f"node/{m}"] = ("c", [self.exe, "node", "--id", str(m), "--run", self.run,
                                      "--connect", f"{self.hub}#bind={addr}:0", *lease,
                                      *self.tls["c"]])  # fmt: skip
        out["cc"] = ("b", self._peer("b", self.b, ["coordinator", "--run", self.run, *cc]))
        return out


class Run:
    """One run's processes, each started with ``ip netns exec NS crn-hil ROLE ...``."""

    def __init__(self, hosts: Hosts, tmp: Path, run_id: str):
        self.hosts, self.tmp = hosts, tmp
        self.out = tmp / f"{run_id}.mcap"
        self.cmd = Commands(ADDRESSES["a"][0], ADDRESSES["b"][0], ADDRESSES["c"],
                            _make_certs(tmp), str(self.out), str(CRN_HIL), run_id)  # fmt: skip
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.watch: Watch | None = None

    def start(self, name: str, host: str, argv: list[str], pipe: bool = False):
        """``argv`` in the host's namespace, its output in a log (stdout piped: ``pipe``)."""
        log = self.logs[name] = self.tmp / f"{name.replace('/', '-')}.log"
        with open(log, "wb") as f:
            out = {"stdout": subprocess.PIPE, "text": True} if pipe else {"stdout": f}
            p = subprocess.Popen([*self.hosts.exec(host), *argv], stdin=subprocess.DEVNULL,
                                 stderr=f if pipe else subprocess.STDOUT, **out)  # fmt: skip
        self.procs[name] = p
        return p

    def up(self, frames: int, cc: list[str]) -> Watch:
        """Every process of the run (the watcher once the hub is up); ``cc``: the
        coordinator's own options."""
        cmds = self.cmd.argv(frames, cc)
        self.start("hub", *cmds.pop("hub"))
        watch = [sys.executable, str(HERE / "bus_watch.py"), "--connect", self.cmd.hub,
                 "--run", self.cmd.run, *self.cmd.tls["a"]]  # fmt: skip
        w = self.watch = Watch(self.start("watch", "a", watch, pipe=True))
        w.wait(lambda ln: ln == "up", 120)
        for name, (host, argv) in cmds.items():
            self.start(name, host, argv)
        return w

    def wait(self, name: str, timeout_s: float = 120) -> int:
        try:
            return self.procs[name].wait(timeout_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{name} still running after {timeout_s} s: {self.log(name)}")

    def log(self, name: str) -> str:
        return self.logs[name].read_text(errors="replace")

    def stop(self) -> None:
        """Every process of the run ended (SIGTERM, then SIGKILL), none left in a namespace."""
        for p in self.procs.values():
            if p.poll() is None:
                p.terminate()
        for p in self.procs.values():
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(15)
        if self.watch is not None:
            self.watch.close()


@pytest.fixture
def run(hosts, tmp_path):
    r = Run(hosts, tmp_path, "mh")
    try:
        yield r
    finally:
        r.stop()
        for host, addrs in ADDRESSES.items():
            for i in range(len(addrs)):
                hosts.set_link(host, i, up=True)
        assert not any(hosts.pids().values()), f"left in the namespaces: {hosts.pids()}"


def _own_addresses(run: Run) -> dict[str, str]:
    """name -> the address every socket of that process must be on (its namespace's own)."""
    own = {"hub": "a", "watch": "a", "recorder": "a", "emulator": "b", "cc": "b"}
    out = {name: ADDRESSES[host][0] for name, host in own.items()}
    return out | {f"node/{m}": addr for m, addr in enumerate(ADDRESSES["c"])}


def _check_sockets(run: Run) -> int:
    """Every TCP socket of every process (the watcher's too) is on its own namespace's
    address, and its peer on one of the namespaces'; no UDP socket. Returns how many."""
    everywhere = {a for addrs in ADDRESSES.values() for a in addrs}
    n = 0
    for name, addr in _own_addresses(run).items():
        socks = inet_sockets(run.procs[name].pid)
        assert socks, f"{name} holds no socket"
        for proto, (local, _), (remote, rport) in socks:
            assert proto == "tcp", (name, proto, local)
            assert local == addr, (name, local, remote)
            assert remote in everywhere or (remote, rport) == ("0.0.0.0", 0), (name, remote)
        n += len(socks)
    return n


@pytest.mark.zenoh
@pytest.mark.netns
def test_across_hosts_a_short_cut_loses_nothing(run, hosts, tmp_path):
    """Node 1's link down for 2 s mid-run (``--realtime``): the lockstep waits and resumes;
    the recording equals the in-process run's; the metadata (and ``crn-hil info``) tell
    which frame waited, how long and for which node, and every deadline missed."""
    frames = 80
    w = run.up(frames, ["--realtime"])
    w.frame(2)
    sockets = _check_sockets(run)
    t_cut = w.frame(CUT_AT - 1)
    hosts.set_link("c", 1, up=False)
    time.sleep(CUT_S)
    hosts.set_link("c", 1, up=True)
    t_up = time.monotonic()
    assert run.wait("cc") == 0, run.log("cc")
    assert run.wait("recorder") == 0, run.log("recorder")
    for name in ("emulator", "node/0", "node/1", "node/2"):
        assert run.wait(name, 30) == 0, run.log(name)
    ref = dist._inproc_log(tmp_path / "inproc.mcap", POLICY, frames)
    assert first_difference(ref, run.out) is None
    rep = bus_report(run.out)
    assert rep["missing"] == {} and rep["dropped"] == {}
    held = {int(k): v for k, v in rep["held_up"].items()}
    k_held = max(held, key=lambda k: held[k]["s"])
    # the frame in flight when the link went down waited at least as long as it was down
    assert k_held >= CUT_AT and held[k_held]["node"] == 1 and held[k_held]["s"] >= CUT_S - 0.1
    late = {int(k): ms for k, ms in rep["deadline_misses_ms"].items()}
    assert int(rep["late_frames"]) == len(late) and k_held in late
    assert late[k_held] >= (CUT_S - 2 * 0.0524288) * 1e3  # its deadline passed in the cut
    info = subprocess.run([str(CRN_HIL), "info", str(run.out)], capture_output=True, text=True)
    assert info.returncode == 0, info.stderr
    assert f"{k_held}: {held[k_held]['s']:.2f} s (node 1)" in info.stdout
    assert f"missed deadlines: {len(late)} frame" in info.stdout
    print(f"short cut: {sockets} sockets checked; cut after frame {CUT_AT - 1} "
          f"({t_up - CUT_S - t_cut:.2f} s later) for {CUT_S} s; held {held}; "
          f"late frames {len(late)}, worst {max(late.values()):.1f} ms")  # fmt: skip


@pytest.mark.zenoh
@pytest.mark.netns
def test_across_hosts_a_permanent_cut_goes_on_without_the_node(run, hosts, tmp_path):
    """Node 1's link down for good: past its lease the hub closes the link, the coordinator
    drops the node (``gone``) and the run goes on to the end without it; the file is
    complete, equal to the in-process run's up to the drop; node 1 ends with one error line."""
    frames = 60
    w = run.up(frames, ["--realtime"])
    w.frame(CUT_AT - 1)
    hosts.set_link("c", 1, up=False)
    t_cut, t_cut_wall = time.monotonic(), time.time()
    drop = w.wait(lambda ln: ln.startswith("dropped node 1 "), 120)
    t_drop = float(drop.split("t=")[1])
    assert run.wait("cc") == 0, run.log("cc")
    assert run.wait("recorder") == 0, run.log("recorder")
    t_end = time.monotonic()
    for name in ("emulator", "node/0", "node/2"):
        assert run.wait(name, 30) == 0, run.log(name)
    assert run.wait("node/1", 60) == 2
    t_node = run.logs["node/1"].stat().st_mtime - t_cut_wall  # when it wrote its error
    errors = [ln for ln in run.log("node/1").splitlines() if ln.strip()]
    assert errors == [errors[0]] and errors[0].startswith("error: node 1: the coordinator left")
    rep = bus_report(run.out)
    k = rep["dropped"]["1"]["frame"]
    assert rep["dropped"] == {"1": {"frame": k, "reason": "gone"}} and k >= CUT_AT
    assert rep["missing"] == {"1": list(range(k, frames))}
    assert rep["held_up"][str(k)]["node"] == 1
    log = open_run_log(run.out)
    assert log.scan().complete and rep["frames_recorded"] == str(frames)
    assert log.topic_stats[topics.estimate(1)].messages == k  # every one before the drop
    errors = [(e.name, e.message) for e in recorded_events(run.out) if e.level == ERROR]
    said = f"frame {k}: dropped for the rest of the run (its liveliness token went)"
    assert errors == [("node/1", said + ", the CC went on without its estimate")]
    ref = dist._inproc_log(tmp_path / "inproc.mcap", POLICY, frames)
    diff = first_difference(ref, run.out)
    assert diff is not None and diff.frame == k, diff  # every frame before the drop is equal
    print(f"permanent cut after frame {CUT_AT - 1}: dropped at frame {k} "
          f"{t_drop - t_cut:.2f} s after the cut ({drop}); run ended {t_end - t_cut:.2f} s "
          f"after the cut; node 1 ended {t_node:.2f} s after it: {errors[0]}; "
          f"first difference: {diff.describe()}")  # fmt: skip


def test_the_readme_shows_these_commands():
    """The README's multi-machine commands are these tests' own, with placeholders: the
    addresses ``$A``, ``$B`` and the node's ``$N``, ``$TLS`` for the machine's --tls-*."""
    readme = (HERE.parent / "README.md").read_text()
    tls = {h: ["$TLS"] for h in ADDRESSES}
    cmds = Commands("$A", "$B", ["$N"] * 3, tls, "mh.mcap").argv(80, ["--realtime"])
    for name in ("hub", "recorder", "emulator", "node/0", "cc"):
        line = " ".join(cmds[name][1])
        assert line in readme, line
