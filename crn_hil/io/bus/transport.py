"""The message bus: a ``Transport`` with an in-process and a Zenoh implementation.

Every actor loop (``crn_hil.io.bus.protocol``) talks only through this interface: publish
codec bytes under a key, subscribe to key expressions (received messages land in one
inbox queue; callbacks only enqueue), liveliness tokens for readiness, one served value
(the run info). ``InprocHub`` connects transports of one process (tests, threads);
``ZenohTransport`` is a Zenoh session (router = the hub, or client of a hub).

Zenoh settings that matter: multicast scouting off; listen only on the endpoint given
(``crn-hil record``: a Unix socket in its private run directory); the run's credentials
(``crn_hil.io.bus.security``: user/password, mutual TLS); a worker is either a ``client``
of the ``router`` (everything goes through the hub; gossip off) or a ``peer`` with gossip
on that listens on its own endpoint (``crn-hil record``: a socket of its own in the run
directory) and links directly with every other peer (a peer with gossip off sees
nothing); BLOCK congestion control + reliable for every put; the block timeout raised so
a slow recorder is back-pressured, not disconnected; ``connect/timeout_ms`` so an
unreachable hub is a clear error, not a hang; ``lease_s``, Zenoh's lease: how long the
other sessions keep a link to this one open while they hear nothing on it (Zenoh's own
default, 10 s, if None). A link cut for less loses nothing (its messages are resent);
past it the link is closed and this session's liveliness tokens go.
Received samples are put into one unbounded inbox by callbacks that run on Zenoh's own
network thread (``indirect=False``: no extra Python thread per subscriber, one thread
hand-off per message, and the callbacks do not keep a process alive).
"""

from __future__ import annotations

import json
import os
import queue
import socket
import threading
from typing import NamedTuple, Protocol

from crn_hil.errors import TransportError
from crn_hil.io.bus import security
from crn_hil.io.bus.security import OPEN, Credentials

DEFAULT_CONNECT_TIMEOUT_S = 10.0
ZENOH_LEASE_S = 10.0  # Zenoh's own default lease (a session's ``lease_s`` None)
BLOCK_WAIT_BEFORE_CLOSE_US = 600_000_000  # 10 min: back-pressure instead of dropping a link


class BusMessage(NamedTuple):
    """One inbox entry. kind: ``put`` (a sample), ``alive`` / ``gone`` (liveliness)."""

    key: str
    payload: bytes
    sender: str = ""
    kind: str = "put"


class Transport(Protocol):
    sender_id: str  # what each put carries: "role|pid=...|zid=<zid>"
    zid: str  # this session's id (a key chunk: the readiness tokens name their owner by it)

    def publish(self, key: str, payload: bytes) -> None: ...
    def subscribe(self, key_expr: str) -> None: ...
    def unsubscribe(self, key_expr: str) -> None: ...
    def watch_alive(self, key_expr: str) -> None: ...
    def declare_alive(self, key: str) -> None: ...
    def serve(self, key: str, payload: bytes) -> None: ...
    def fetch(self, key: str, timeout_s: float) -> bytes | None: ...
    def recv(self, timeout_s: float | None) -> BusMessage | None: ...
    def close(self) -> None: ...


def key_matches(expr: str, key: str) -> bool:
    """Zenoh-style match: ``*`` is one chunk, ``**`` any number of chunks."""
    e, k = expr.split("/"), key.split("/")

    def m(i: int, j: int) -> bool:
        if i == len(e):
            return j == len(k)
        if e[i] == "**":
            return any(m(i + 1, jj) for jj in range(j, len(k) + 1))
        return j < len(k) and (e[i] == "*" or e[i] == k[j]) and m(i + 1, j + 1)

    return m(0, 0)


def free_port() -> int:
    """A free TCP port on 127.0.0.1 (bind :0, close; racy in theory, fine on one box)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def local_endpoint(port: int | None = None) -> str:
    return f"tcp/127.0.0.1:{port if port is not None else free_port()}"


def unix_endpoint(path: str | os.PathLike) -> str:
    """A Unix-domain stream socket at ``path``: only users who may enter its directory can
    connect to it."""
    return f"unixsock-stream/{os.fspath(path)}"


def sender_tag(role: str) -> str:
    return f"{role}|pid={os.getpid()}"


# -- in-process ---------------------------------------------------------------------------
class InprocHub:
    """Routes between ``InprocTransport``s of one process (same semantics, no sockets)."""

    def __init__(self):
        self.lock = threading.Lock()
        self.members: list[InprocTransport] = []
        self.tokens: dict[str, InprocTransport] = {}
        self.served: dict[str, bytes] = {}
        self.count = 0

    def transport(self, role: str) -> InprocTransport:
        with self.lock:
            self.count += 1
        t = InprocTransport(self, role, f"inproc{self.count}")
        with self.lock:
            self.members.append(t)
        return t

    def _liveliness(self, key: str, kind: str) -> None:
        for t in list(self.members):
            if any(key_matches(e, key) for e in t.watches):
                t.inbox.put(BusMessage(key, b"", "", kind))


class InprocTransport:
    def __init__(self, hub: InprocHub, role: str, zid: str):
        self.hub, self.zid = hub, zid
        self.sender_id = f"{sender_tag(role)}|zid={zid}"
        self.inbox: queue.Queue[BusMessage] = queue.Queue()
        self.subs: list[str] = []
        self.watches: list[str] = []
        self.tokens: list[str] = []

    def publish(self, key: str, payload: bytes) -> None:
        msg = BusMessage(key, bytes(payload), self.sender_id)
        for t in list(self.hub.members):
            if any(key_matches(e, key) for e in t.subs):
                t.inbox.put(msg)

    def subscribe(self, key_expr: str) -> None:
        self.subs.append(key_expr)

    def unsubscribe(self, key_expr: str) -> None:
        if key_expr in self.subs:
            self.subs.remove(key_expr)

    def watch_alive(self, key_expr: str) -> None:
        self.watches.append(key_expr)
        with self.hub.lock:
            existing = [k for k in self.hub.tokens if key_matches(key_expr, k)]
        for k in existing:
            self.inbox.put(BusMessage(k, b"", "", "alive"))

    def declare_alive(self, key: str) -> None:
        with self.hub.lock:
            self.hub.tokens[key] = self
        self.tokens.append(key)
        self.hub._liveliness(key, "alive")

    def serve(self, key: str, payload: bytes) -> None:
        self.hub.served[key] = payload

    def fetch(self, key: str, timeout_s: float) -> bytes | None:
        return self.hub.served.get(key)

    def recv(self, timeout_s: float | None) -> BusMessage | None:
        try:
            return self.inbox.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def close(self) -> None:
        with self.hub.lock:
            if self in self.hub.members:
                self.hub.members.remove(self)
            for k in self.tokens:
                self.hub.tokens.pop(k, None)
        for k in self.tokens:
            self.hub._liveliness(k, "gone")
        self.tokens = []


# -- Zenoh ----------------------------------------------------------------------------------
def _check_endpoint(endpoint: str) -> None:
    if not endpoint.startswith(("tcp/", "udp/", "tls/", "quic/", "unixsock-stream/")):
        raise TransportError(
            f"endpoint {endpoint!r} is not a Zenoh locator; use e.g. tcp/127.0.0.1:7447"
        )


def session_config(
    mode: str,
    endpoint: str,
    connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
    peer_listen: str | None = None,
    creds: Credentials = OPEN,
    lease_s: float | None = None,
):
    """Zenoh config: a ``router`` listening on ``endpoint``, a ``client`` connecting to it,
    or a ``peer`` connecting to it and listening on ``peer_listen`` (gossip on, so the peers
    find each other's endpoints through the router and link directly). ``creds``: how the
    session authenticates itself and the sessions that link to it; ``lease_s``: its lease
    (the module docstring)."""
    import zenoh

    _check_endpoint(endpoint)
    security.check_endpoints(creds, [endpoint] + ([peer_listen] if peer_listen else []))
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    # gossip only carries endpoints over links that exist (no multicast): the router needs
    # it to introduce its peers to each other; a client has no use for it
    c.insert_json5("scouting/gossip/enabled", json.dumps(mode != "client"))
    c.insert_json5(
        "transport/link/tx/queue/congestion_control/block/wait_before_close",
        str(BLOCK_WAIT_BEFORE_CLOSE_US),
    )
    c.insert_json5("scouting/delay", "0")  # no multicast to wait for; readiness is our own
    security.apply(creds, c)
    if lease_s is not None:
        c.insert_json5("transport/link/tx/lease", str(max(int(lease_s * 1000), 1)))
    if mode == "router":
        c.insert_json5("listen/endpoints", json.dumps([endpoint]))
        return c
    if mode == "peer":
        if peer_listen is None:
            raise TransportError("a peer needs its own listen endpoint, e.g. tcp/127.0.0.1:0")
        _check_endpoint(peer_listen)
        c.insert_json5("listen/endpoints", json.dumps([peer_listen]))
        c.insert_json5("connect/exit_on_failure", "true")
    elif mode == "client":
        c.insert_json5("listen/endpoints", "[]")
    else:
        raise TransportError(f"session mode {mode!r}: use router, peer or client")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("connect/timeout_ms", str(max(int(connect_timeout_s * 1000), 1)))
    c.insert_json5(
        "connect/retry", "{period_init_ms: 100, period_max_ms: 500, period_increase_factor: 2}"
    )
    return c


def open_session(
    mode: str,
    endpoint: str,
    connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
    peer_listen: str | None = None,
    creds: Credentials = OPEN,
    lease_s: float | None = None,
):
    import zenoh

    config = session_config(mode, endpoint, connect_timeout_s, peer_listen, creds, lease_s)
    try:
        return zenoh.open(config)
    except zenoh.ZError as err:
        exc = str(err).split(" at /")[0].strip()
        if mode == "router":
            raise TransportError(
                f"cannot listen on {endpoint} ({exc}); is the port in use? choose another "
                "--listen address"
            ) from None
        refused = "" if creds.open else "; or it refused this process's credentials"
        fix = "--connect" if creds.open else "--connect and the --auth-file / --tls-* files"
        raise TransportError(
            f"cannot reach the Zenoh hub at {endpoint} within {connect_timeout_s:g} s ({exc}"
            f"{refused}); start the hub (crn-hil hub / crn-hil record) first or fix {fix}"
        ) from None


class ZenohTransport:
    """A Zenoh session as a Transport: the hub (``listen``: router) or a worker
    (``connect``: a client of the hub, or with ``peer_listen`` a peer that links directly
    with the other peers). Use as a context manager: closing the session ends its links."""

    def __init__(
        self,
        role: str,
        *,
        connect: str | None = None,
        listen: str | None = None,
        connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
        peer_listen: str | None = None,
        creds: Credentials = OPEN,
        lease_s: float | None = None,
    ):
        import zenoh

        self._z = zenoh
        if (connect is None) == (listen is None):
            raise TransportError("give exactly one of --connect ENDPOINT or --listen ENDPOINT")
        if connect is not None:
            mode, endpoint = ("client" if peer_listen is None else "peer"), connect
        else:
            mode, endpoint = "router", listen
        self.endpoint, self.mode = endpoint, mode
        self.session = open_session(mode, endpoint, connect_timeout_s, peer_listen, creds, lease_s)
        self.zid = str(self.session.zid())
        self.sender_id = f"{sender_tag(role)}|zid={self.zid}"
        self._att = self.sender_id.encode()
        self.inbox: queue.SimpleQueue[BusMessage] = queue.SimpleQueue()  # unbounded
        self._pubs: dict[str, object] = {}
        self._subs: dict[str, object] = {}
        self._keep: list[object] = []
        self._senders: dict[bytes, str] = {}
        self._closed = False

    def __enter__(self) -> ZenohTransport:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _direct(self, fn):
        """``fn`` called on Zenoh's network thread (no Python thread of its own)."""
        return self._z.handlers.Callback(fn, indirect=False)

    def _on_sample(self, sample) -> None:
        att = sample.attachment
        sender = ""
        if att is not None:
            raw = att.to_bytes()
            sender = self._senders.get(raw) or self._senders.setdefault(
                raw, raw.decode("utf-8", "replace")
            )
        self.inbox.put(BusMessage(str(sample.key_expr), sample.payload.to_bytes(), sender))

    def _on_alive(self, sample) -> None:
        kind = "gone" if sample.kind == self._z.SampleKind.DELETE else "alive"
        self.inbox.put(BusMessage(str(sample.key_expr), b"", "", kind))

    def publish(self, key: str, payload: bytes) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            z = self._z
            pub = self.session.declare_publisher(
                key,
                congestion_control=z.CongestionControl.BLOCK,
                reliability=z.Reliability.RELIABLE,
            )
            self._pubs[key] = pub
        pub.put(payload, attachment=self._att)

    def subscribe(self, key_expr: str) -> None:
        self._subs[key_expr] = self.session.declare_subscriber(
            key_expr, self._direct(self._on_sample)
        )

    def unsubscribe(self, key_expr: str) -> None:
        sub = self._subs.pop(key_expr, None)
        if sub is not None:
            sub.undeclare()

    def watch_alive(self, key_expr: str) -> None:
        self._keep.append(
            self.session.liveliness().declare_subscriber(
                key_expr, self._direct(self._on_alive), history=True
            )
        )

    def declare_alive(self, key: str) -> None:
        self._keep.append(self.session.liveliness().declare_token(key))

    def serve(self, key: str, payload: bytes) -> None:
        data = bytes(payload)
        self._keep.append(
            self.session.declare_queryable(key, self._direct(lambda q: q.reply(key, data)))
        )

    def fetch(self, key: str, timeout_s: float) -> bytes | None:
        for rep in self.session.get(key, timeout=timeout_s):
            if rep.ok is not None:
                return rep.ok.payload.to_bytes()
        return None

    def recv(self, timeout_s: float | None) -> BusMessage | None:
        try:
            return self.inbox.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.session.close()
