"""Live-process and socket scans for the bus tests (a /proc scan, no psutil)."""

import contextlib
import os
import socket
from pathlib import Path

_HELPERS = (b"multiprocessing.forkserver", b"multiprocessing.resource_tracker")


def procs() -> dict[int, tuple[int, bytes]]:
    """pid -> (parent pid, command line) of every live process (a /proc scan, no psutil)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            cmd = (d / "cmdline").read_bytes()
        except OSError:
            continue
        if fields[0] != "Z":
            out[int(d.name)] = (int(fields[1]), cmd)
    return out


def descendants(pid: int, helpers: bool = False) -> list[int]:
    """Live descendants of ``pid``; without the multiprocessing forkserver and resource
    tracker (long-lived helpers of the parent) unless ``helpers``."""
    table, out, todo = procs(), [], [(pid, False)]
    while todo:
        parent, parent_is_helper = todo.pop()
        for p, (pp, cmd) in table.items():
            if pp == parent:
                # a forkserver child keeps the server's command line: a role, not a helper
                helper = any(h in cmd for h in _HELPERS) and not parent_is_helper
                todo.append((p, helper))
                if helpers or not helper:
                    out.append(p)
    return out


def tcp_sockets(pids) -> list[tuple[str, str, str]]:
    """(local address, remote address, state) of every TCP socket the processes hold, hex
    as in /proc/net/tcp{,6} (127.0.0.1:port is ``0100007F:XXXX``; state 0A = listening)."""
    inodes = socket_inodes(pids)
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[9] in inodes:
                out.append((f[1], f[2], f[3]))
    return out


def unix_sockets(pids) -> list[str]:
    """Paths of the Unix sockets the processes hold (from /proc/net/unix; "" if unnamed)."""
    inodes = socket_inodes(pids)
    out = []
    for line in Path("/proc/net/unix").read_text().splitlines()[1:]:
        f = line.split()
        if f[6] in inodes:
            out.append(f[7] if len(f) > 7 else "")
    return out


def socket_inodes(pids) -> set[str]:
    inodes = set()
    for pid in pids:
        with contextlib.suppress(OSError):
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                with contextlib.suppress(OSError):
                    link = os.readlink(fd)
                    if link.startswith("socket:["):
                        inodes.add(link[8:-1])
    return inodes


def _inet(hex_addr: str) -> tuple[str, int]:
    """``0100007F:1F90`` (as in /proc/net/tcp, tcp6, udp, udp6) as ("127.0.0.1", 8080)."""
    addr, port = hex_addr.split(":")
    raw = bytes.fromhex(addr)
    words = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))  # host-order words
    if len(words) == 16 and words[:12] == b"\0" * 10 + b"\xff\xff":
        words = words[12:]  # an IPv4-mapped IPv6 address
    family = socket.AF_INET if len(words) == 4 else socket.AF_INET6
    return socket.inet_ntop(family, words), int(port, 16)


def inet_sockets(pid: int) -> list[tuple[str, tuple[str, int], tuple[str, int]]]:
    """(protocol, local (address, port), remote (address, port)) of every TCP and UDP socket
    the process holds, read from its own network namespace's tables (/proc/PID/net/*)."""
    inodes = socket_inodes([pid])
    out = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        with contextlib.suppress(OSError):
            for line in Path(f"/proc/{pid}/net/{proto}").read_text().splitlines()[1:]:
                f = line.split()
                if f[9] in inodes:
                    out.append((proto, _inet(f[1]), _inet(f[2])))
    return out
