"""Network namespaces as the hosts of a distributed run, for the multi-host tests (root only).

Layout (``Hosts``): a switch namespace holds a Linux bridge; each host namespace has one
veth pair per address, its far end a port of the bridge; nothing is routed out of them and
the addresses exist only inside them (IPv6 off, so no link-local addresses either):

* ``a``: 10.231.0.1 (the hub and the recorder)
* ``b``: 10.231.0.2 (the coordinator and the emulator)
* ``c``: 10.231.0.10, .11, .12, one veth each (node 0, 1, 2). Three addresses on one
  subnet in one namespace: each answers ARP only on its own veth, and a socket bound to
  one leaves through that veth (a routing table per source address), so each node has a
  link of its own that ``cut`` can take down without touching the others.

The namespaces are named ``crnmh<pid>-<host>`` after the process that makes them.
``sweep_stale()`` removes those of processes that no longer run (a test run that was
killed), with every process still inside them; the processes started through ``exec()``
end with the process that started them anyway (a parent-death signal).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

PREFIX = "crnmh"
SUBNET = "10.231.0"
ADDRESSES = {"a": [f"{SUBNET}.1"], "b": [f"{SUBNET}.2"], "c": [f"{SUBNET}.1{m}" for m in range(3)]}


def ip(*args: str, check: bool = True) -> str:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if check and r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")
    return r.stdout


def namespaces() -> list[str]:
    """The names in ``ip netns list``."""
    return [ln.split()[0] for ln in ip("netns", "list").splitlines() if ln.strip()]


def cannot_make_namespaces() -> str | None:
    """Why this process cannot make the test's namespaces (None: it can)."""
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is needed to make network namespaces"
    if os.geteuid() != 0:
        return "making network namespaces and veth pairs needs root"
    probe = f"{PREFIX}{os.getpid()}-probe"
    try:
        ip("netns", "add", probe)
    except RuntimeError as exc:
        return f"cannot make a network namespace here ({exc})"
    ip("netns", "del", probe)
    return None


def pids_in(ns: str) -> list[int]:
    return [int(p) for p in ip("netns", "pids", ns, check=False).split()]


def kill_inside(ns: str) -> None:
    """SIGKILL every process in the namespace ``ns`` (ours: started there by a test)."""
    for pid in pids_in(ns):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def sweep_stale() -> list[str]:
    """Remove the namespaces of test runs that no longer run; returns their names."""
    gone = []
    for ns in namespaces():
        m = re.fullmatch(rf"{PREFIX}(\d+)-\w+", ns)
        if m and not Path(f"/proc/{m.group(1)}").exists():
            kill_inside(ns)
            ip("netns", "del", ns, check=False)
            gone.append(ns)
    return gone


class Hosts:
    """The switch and the hosts ``a``, ``b``, ``c`` (module docstring); ``close()`` stops
    every process left inside them and deletes them (their veths go with them)."""

    def __init__(self):
        self.tag = f"{PREFIX}{os.getpid()}"
        self.ns = {h: f"{self.tag}-{h}" for h in ("sw", *ADDRESSES)}
        self.made: list[str] = []

    def create(self) -> Hosts:
        for ns in self.ns.values():
            ip("netns", "add", ns)
            self.made.append(ns)
            self._sysctl(
                ns, "net.ipv6.conf.all.disable_ipv6=1", "net.ipv6.conf.default.disable_ipv6=1"
            )
            ip("-n", ns, "link", "set", "lo", "up")
        sw = self.ns["sw"]
        ip("-n", sw, "link", "add", "br0", "type", "bridge")
        ip("-n", sw, "link", "set", "br0", "up")
        c = self.ns["c"]
        for key in ("all", "default"):  # ARP answered and sent only by an address's own veth
            conf = f"net.ipv4.conf.{key}"
            self._sysctl(c, f"{conf}.arp_ignore=1", f"{conf}.arp_announce=2", f"{conf}.rp_filter=0")
        for host, addrs in ADDRESSES.items():
            for i, addr in enumerate(addrs):
                self._veth(host, i, addr)
        return self

    def _veth(self, host: str, i: int, addr: str) -> None:
        ns, sw = self.ns[host], self.ns["sw"]
        inner, port = f"e-{host}{i}", self.port(host, i)
        ip("-n", sw, "link", "add", port, "type", "veth", "peer", "name", inner, "netns", ns)
        ip("-n", sw, "link", "set", port, "master", "br0", "up")
        ip("-n", ns, "addr", "add", f"{addr}/24", "dev", inner)
        ip("-n", ns, "link", "set", inner, "up")
        if len(ADDRESSES[host]) > 1:  # what leaves from addr leaves through its own veth
            table = str(100 + i)
            ip("-n", ns, "rule", "add", "from", addr, "table", table)
            ip(
                "-n",
                ns,
                "route",
                "add",
                f"{SUBNET}.0/24",
                "dev",
                inner,
                "src",
                addr,
                "table",
                table,
            )

    @staticmethod
    def _sysctl(ns: str, *settings: str) -> None:
        subprocess.run(["ip", "netns", "exec", ns, "sysctl", "-qw", *settings], check=True,
                       capture_output=True, timeout=30)  # fmt: skip

    @staticmethod
    def port(host: str, i: int) -> str:
        """The bridge port of the host's i-th veth (in the switch namespace)."""
        return f"p-{host}{i}"

    def exec(self, host: str) -> list[str]:
        """The command prefix that runs a command inside the host's namespace; with
        ``setpriv`` the command is also killed when the process that starts it dies."""
        reaper = ["setpriv", "--pdeathsig", "KILL"] if shutil.which("setpriv") else []
        return [*reaper, "ip", "netns", "exec", self.ns[host]]

    def set_link(self, host: str, i: int, up: bool) -> None:
        """Take the host's i-th link down (its bridge port: the cable pulled) or up again."""
        ip("-n", self.ns["sw"], "link", "set", self.port(host, i), "up" if up else "down")

    def pids(self) -> dict[str, list[int]]:
        return {h: pids_in(ns) for h, ns in self.ns.items() if ns in self.made}

    def close(self) -> None:
        for ns in self.made:
            kill_inside(ns)
        deadline = time.monotonic() + 10
        while any(self.pids().values()) and time.monotonic() < deadline:
            time.sleep(0.05)
        for ns in self.made:
            ip("netns", "del", ns, check=False)
        self.made = []

    def left(self) -> list[str]:
        """Namespaces of this object that still exist."""
        return [ns for ns in namespaces() if ns.startswith(f"{self.tag}-")]
