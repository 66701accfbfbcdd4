"""The processes of a distributed run as plain functions: ``node_main(conf, ...)`` and so on.

Each role opens its Zenoh session from a :class:`BusConf` (connect to a hub as a client, or
as a peer with ``peer_listen``; or ``listen`` to be the hub) and runs the role's loop
(``crn_hil.io.bus.node``, ``emulator``, ``coordinator``, ``recorder``). The same functions
run under the ``crn-hil node | coordinator | emulator | recorder | hub`` commands, in the
forkserver children of ``crn-hil record`` and in tests.

A :class:`RoleCall` is one process of a run as data: the role, its conf and its keyword
arguments. ``run()`` calls the role in this process; ``argv()`` spells the same call as the
role's command line (``python -m crn_hil.cli <role> ...``), from one table of option names.

``lifeline``: the file descriptor of the process's end of its lifeline to ``crn-hil
record`` (``crn_hil.io.bus.lifeline``): the role ends when the parent does and reports how
it ended; such a child also prints nothing but its errors.
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from crn_hil.errors import CrnHilError, RecordingError, TransportError
from crn_hil.io.bus import lifeline as life
from crn_hil.io.bus import protocol
from crn_hil.io.bus.coordinator import run_coordinator
from crn_hil.io.bus.defaults import DEFAULT_FRAME_TIMEOUT_S, DEFAULT_STARTUP_TIMEOUT_S
from crn_hil.io.bus.emulator import run_emulator
from crn_hil.io.bus.node import run_node
from crn_hil.io.bus.recorder import run_recorder
from crn_hil.io.bus.security import OPEN, Credentials
from crn_hil.io.bus.transport import DEFAULT_CONNECT_TIMEOUT_S, ZENOH_LEASE_S, ZenohTransport
from crn_hil.io.log import codec
from crn_hil.io.log.codec import RunInfo
from crn_hil.io.log.writer import DEFAULT_CHUNK_SIZE, RunLogWriter

#: how long a role waits for the recorder's run info before giving up
RUN_INFO_TIMEOUT_S = 60.0


def _echo(message: str, err: bool = False) -> None:
    print(message, file=sys.stderr if err else sys.stdout, flush=True)


Echo = Callable[..., None]  # echo(message, err=False), as click.echo


@dataclass(frozen=True)
class BusConf:
    """Where a process's Zenoh session goes: ``connect`` a hub (a client; a peer listening
    on ``peer_listen`` if given) or ``listen`` (be the hub); ``creds``: how it proves that it
    belongs to the run (``crn_hil.io.bus.security``); ``lease_s``: how long the others keep
    its link open while they hear nothing on it (Zenoh's lease; None: Zenoh's 10 s)."""

    connect: str | None = None
    listen: str | None = None
    connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S
    peer_listen: str | None = None
    creds: Credentials = OPEN
    lease_s: float | None = None

    def open(self, role: str) -> ZenohTransport:
        if self.connect is None and self.listen is None:
            raise TransportError(
                "give --connect ENDPOINT (the hub) or --listen ENDPOINT (be the hub)"
            )
        if self.peer_listen is not None and self.connect is None:
            raise TransportError("--peer-listen goes with --connect ENDPOINT (the hub)")
        if self.peer_listen is not None and self.creds.auth_file is not None:
            # measured: now and then two peers that open links to each other at the same
            # time both refuse the other's credentials, and the run does not start
            raise TransportError(
                "--auth-file does not go with --peer-listen (Zenoh's user/password check is "
                "unreliable between peers); leave out --peer-listen, or use --tls-*"
            )
        return ZenohTransport(
            role,
            connect=self.connect,
            listen=self.listen,
            connect_timeout_s=self.connect_timeout_s,
            peer_listen=self.peer_listen,
            creds=self.creds,
            lease_s=self.lease_s,
        )

    def argv(self) -> list[str]:
        out = [] if self.connect is None else ["--connect", self.connect]
        out += [] if self.listen is None else ["--listen", self.listen]
        out += ["--connect-timeout", str(self.connect_timeout_s)]
        out += [] if self.peer_listen is None else ["--peer-listen", self.peer_listen]
        out += [] if self.lease_s is None else ["--lease", str(self.lease_s)]
        return out + self.creds.argv()


def sigterm_as_interrupt() -> None:
    """SIGTERM raises KeyboardInterrupt, so a role finishes up (the recorder its file)."""

    def handler(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, handler)


def _replay_geometry(replay: str | Path | None):
    if replay is None:
        return None
    from crn_hil.io.log.reader import open_run_log
    from crn_hil.io.log.tape import recorded_geometry

    return recorded_geometry(open_run_log(replay))


def _context(t, run_id: str, replay) -> protocol.RunContext:
    info = protocol.fetch_run_info(t, run_id, RUN_INFO_TIMEOUT_S)
    return protocol.RunContext.from_info(info, _replay_geometry(replay))


def node_main(
    conf: BusConf,
    run_id: str,
    node_id: int,
    *,
    replay: str | Path | None = None,
    lifeline: int | None = None,
) -> None:
    """One radar node: channel selection (its policy half) and DSP of its IQ."""
    with life.held(lifeline), conf.open(f"node/{node_id}") as t:
        ctx = _context(t, run_id, replay)
        run_node(t, ctx, node_id)


def coordinator_main(
    conf: BusConf,
    run_id: str,
    *,
    replay: str | Path | None = None,
    frame_timeout_s: float = DEFAULT_FRAME_TIMEOUT_S,
    startup_timeout_s: float = DEFAULT_STARTUP_TIMEOUT_S,
    realtime: bool = False,
    wait_for: tuple[str, ...] = (),
    lifeline: int | None = None,
) -> None:
    """The central coordinator: readiness, lockstep, fusion (EKF), the policy's CC half."""
    with life.held(lifeline), conf.open("cc") as t:
        if lifeline is None and frame_timeout_s < ZENOH_LEASE_S:
            _echo(
                f"note: --frame-timeout {frame_timeout_s:g} s is below Zenoh's default lease "
                f"({ZENOH_LEASE_S:g} s): give the nodes --lease {frame_timeout_s:g} or less, "
                "or what queues for a node whose link is cut, once it is dropped, can hold up "
                "the hub",
                err=True,
            )
        ctx = _context(t, run_id, replay)
        run_coordinator(
            t,
            ctx,
            frame_timeout_s=frame_timeout_s,
            startup_timeout_s=startup_timeout_s,
            realtime=realtime,
            also_wait_for=tuple(wait_for),
        )


def emulator_main(
    conf: BusConf,
    run_id: str,
    *,
    replay: str | Path | None = None,
    frame_timeout_s: float = DEFAULT_FRAME_TIMEOUT_S,
    lifeline: int | None = None,
) -> None:
    """The RF front-end emulator: every node's IQ, the interference tape and truth.

    ``replay``: stream this recording's tape as the interference instead of synthesising it.
    A run info with an ``interference`` record (a capture as the tape) has the emulator
    reopen those captures and build the tape the run was planned with.
    """
    with life.held(lifeline), conf.open("emulator") as t:
        ctx = _context(t, run_id, replay)
        source = tape = None
        if replay is not None:
            from crn_hil.io.log.reader import open_run_log
            from crn_hil.io.log.tape import RecordedTape

            source = tape = RecordedTape(open_run_log(replay), ctx.scenario, ctx.frames)
        elif "interference" in ctx.info.extra:
            from crn_hil.io.sigmf_files.interference import source_from_metadata

            md = ctx.info.extra["interference"]
            source = source_from_metadata(md, ctx.scenario, ctx.geometry)
        try:
            run_emulator(t, ctx, frame_timeout_s=frame_timeout_s, source=source)
        finally:
            if tape is not None:
                tape.close()


def recorder_main(
    conf: BusConf,
    info: RunInfo | Path,
    out: Path,
    *,
    force: bool = False,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    compression: str = "zstd",
    views_on: bool = True,
    serve_port: int | None = None,
    nice: int = 0,
    replay: str | Path | None = None,
    lifeline: int | None = None,
    echo: Echo = _echo,
) -> None:
    """The recorder: serves the run info, writes every message of the run to ``out``.

    ``info``: the run's RunInfo, or the file it is encoded in (as ``record`` hands it to its
    children). ``nice``: lower the CPU priority of every thread of this process by that much
    once it is up (the recorder is off the lockstep path and catches up in its waits; its
    start-up is on the path of every process's, so it runs at full priority)."""
    with life.held(lifeline):
        if isinstance(info, Path):
            info = codec.decode("crn_hil.RunInfo", info.read_bytes())
        if out.exists() and not force:
            raise RecordingError(f"{out} already exists; pass --force to overwrite it")
        ctx = protocol.RunContext.from_info(info, _replay_geometry(replay))
        rep = _record(conf, info, ctx, out, force, chunk_size, compression, views_on,
                      serve_port, nice, echo if lifeline is None else None)  # fmt: skip
    if lifeline is None:
        echo(f"recorded {rep.frames} frames, {rep.messages} messages -> {out}")


def _record(conf, info, ctx, out, force, chunk_size, compression, views_on, serve_port, nice, echo):
    """The recorder's session and file around ``run_recorder``; ``echo`` None: quiet."""
    with (
        conf.open("recorder") as t,
        RunLogWriter(out, chunk_size=chunk_size, compression=compression, force=force) as w,
    ):
        w.start(info)
        if echo is not None:
            echo(f"run {info.run_id}: waiting for its processes (--run {info.run_id})")
        live = None
        if serve_port is not None:
            from crn_hil.io.log.live_view import LiveView

            live = LiveView(serve_port)
            (echo or _echo)(f"live view: open {live.url} in Foxglove", err=True)
        try:
            tee = live.log if live else None
            return run_recorder(t, w, ctx, views_on=views_on, tee=tee, nice=nice)
        finally:
            if live is not None:
                live.close()


def hub_main(conf: BusConf, echo: Echo = _echo) -> None:
    """A Zenoh router (the hub) for processes started by hand, listening on
    ``conf.listen``; runs until interrupted."""
    if conf.listen is None or conf.connect is not None:
        raise TransportError("the hub takes --listen ENDPOINT (and no --connect)")
    with ZenohTransport("hub", listen=conf.listen, creds=conf.creds, lease_s=conf.lease_s):
        echo(f"hub listening on {conf.listen} (Ctrl-C to stop)")
        if conf.creds.open and not conf.listen.startswith("unixsock-stream/"):
            echo(
                "note: no --auth-file or --tls-*: any process that reaches "
                f"{conf.listen} can join the runs on this hub",
                err=True,
            )
        try:
            signal.pause()
        except KeyboardInterrupt:
            pass


ROLES: dict[str, Callable[..., None]] = {
    "node": node_main,
    "coordinator": coordinator_main,
    "emulator": emulator_main,
    "recorder": recorder_main,
}

#: every role keyword as its command's option spells it (``crn-hil <role> --help``);
#: a flag for True, repeated for a tuple, left out for None
OPTIONS: dict[str, str] = {
    "node_id": "--id",
    "run_id": "--run",
    "replay": "--replay",
    "frame_timeout_s": "--frame-timeout",
    "startup_timeout_s": "--startup-timeout",
    "realtime": "--realtime",
    "wait_for": "--wait-for",
    "info": "--run-info",
    "out": "--out",
    "force": "--force",
    "chunk_size": "--chunk-size",
    "compression": "--compression",
    "serve_port": "--serve",
    "nice": "--nice",
    "lifeline": "--lifeline",
}
NEGATED: dict[str, str] = {"views_on": "--no-views"}  # a flag for False


@dataclass(frozen=True)
class RoleCall:
    """One process of a run: ``ROLES[role](conf, **kwargs)``."""

    role: str
    conf: BusConf
    kwargs: dict[str, Any] = field(default_factory=dict)

    def run(self) -> None:
        ROLES[self.role](self.conf, **self.kwargs)

    def argv(self) -> list[str]:
        """The same call as the role's command line (after ``crn-hil``)."""
        out = [self.role]
        for key, value in self.kwargs.items():
            if key in NEGATED:
                out += [] if value else [NEGATED[key]]
            elif value is None or value is False:
                continue
            elif value is True:
                out.append(OPTIONS[key])
            elif isinstance(value, tuple | list):
                out += [a for v in value for a in (OPTIONS[key], str(v))]
            else:
                out += [OPTIONS[key], str(value)]
        return out + self.conf.argv()


def run_as_process(call: RoleCall) -> int:
    """Run ``call`` as a whole process would: SIGTERM interrupts; a CrnHilError is one
    ``error:`` line on stderr and status 2; an interrupt is status 130; else 0."""
    sigterm_as_interrupt()
    try:
        call.run()
    except CrnHilError as exc:
        _echo(f"error: {exc}", err=True)
        return life.exit_code(exc)
    except KeyboardInterrupt as exc:
        return life.exit_code(exc)
    return 0
