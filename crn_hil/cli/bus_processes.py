"""``crn-hil node | coordinator | emulator | recorder | hub``: one process of a distributed run.

Each command only parses options and calls its role's function in ``crn_hil.io.bus.roles``
(``node_main(conf, ...)`` and so on; ``conf`` says where the Zenoh session goes:
``--connect`` a hub as a client, or as a peer with ``--peer-listen``; or ``--listen`` to
be the hub/router). The forkserver children of ``crn-hil record`` call the same functions.
The roles (and with them NumPy, Zenoh and the actors) are imported only when a command
runs, so that ``--help`` is quick.
``crn-hil record`` starts them all on loopback; started by hand they can run on several
machines around one hub (docs/distributed.md).
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import click

from crn_hil.cli.options import (
    capture_spec,
    frames_option,
    interference_options,
    param_option,
    resolve_scenario,
    scenario_option,
    single_policy_params,
    start_time_option,
)
from crn_hil.errors import CaptureError, CrnHilError, RecordingError
from crn_hil.io.bus.defaults import DEFAULT_FRAME_TIMEOUT_S, DEFAULT_STARTUP_TIMEOUT_S
from crn_hil.io.bus.security import Credentials, tls_from_options
from crn_hil.io.bus.transport import DEFAULT_CONNECT_TIMEOUT_S
from crn_hil.io.log import DEFAULT_CHUNK_SIZE


def _auth_options(f):
    """--auth-file and --tls-ca/--tls-cert/--tls-key, handed on as ``creds: Credentials``."""

    @functools.wraps(f)
    def with_creds(*args, auth_file, tls_ca, tls_cert, tls_key, **kwargs):
        creds = Credentials(
            Path(auth_file) if auth_file else None, tls_from_options(tls_ca, tls_cert, tls_key)
        )
        return f(*args, creds=creds, **kwargs)

    g = with_creds
    for name, meta, text in (
        ("--tls-key", "FILE", "This process's TLS private key (PEM, readable by you only)."),
        ("--tls-cert", "FILE", "This process's TLS certificate (PEM), signed by --tls-ca; it "
         "must name the address the others connect to (IP or DNS subject alternative name)."),
        ("--tls-ca", "FILE", "Mutual TLS: the CA certificate (PEM) that signs every "
         "certificate of the run. With the three --tls-* options every endpoint is tls/."),
    ):  # fmt: skip
        g = click.option(name, default=None, metavar=meta, help=text)(g)
    return click.option(
        "--auth-file",
        default=None,
        metavar="FILE",
        help="User/password authentication: a file of user:password lines, readable by you "
        "only (chmod 600). The first line is this process's own; every line is accepted "
        "from the processes that connect to it.",
    )(g)


def _bus_options(command):
    """The session options (--connect, --listen, --connect-timeout, --peer-listen and the
    credentials), handed to ``command`` as one ``conf: BusConf``; and --lifeline."""

    @functools.wraps(command)
    def with_conf(*args, connect, listen, connect_timeout, peer_listen, creds, lease, **kwargs):
        from crn_hil.io.bus.roles import BusConf

        conf = BusConf(connect, listen, connect_timeout, peer_listen, creds, lease)
        return command(*args, conf=conf, **kwargs)

    f = _lease_option(_auth_options(with_conf))
    f = click.option(
        "--peer-listen",
        default=None,
        metavar="ENDPOINT",
        help="With --connect: be a Zenoh peer listening on ENDPOINT (e.g. tcp/127.0.0.1:0) "
        "and link directly with the run's other peers, instead of a client whose traffic "
        "all goes through the hub. Every peer must be able to reach ENDPOINT.",
    )(f)
    f = click.option(
        "--lifeline",
        type=click.IntRange(min=0),
        default=None,
        hidden=True,
        help="File descriptor of this process's lifeline to crn-hil record: stop when it "
        "closes, report the exit status on it.",
    )(f)
    f = click.option(
        "--connect-timeout",
        type=click.FloatRange(min=0.1),
        default=DEFAULT_CONNECT_TIMEOUT_S,
        show_default=True,
        help="Seconds to keep trying to reach the hub before giving up with an error.",
    )(f)
    f = click.option(
        "--listen",
        default=None,
        metavar="ENDPOINT",
        help="Be the hub (Zenoh router) listening on ENDPOINT instead of connecting to one.",
    )(f)
    f = click.option(
        "--connect",
        default=None,
        metavar="ENDPOINT",
        help="The hub's Zenoh endpoint, e.g. tcp/127.0.0.1:7447 or tls/192.0.2.10:7447.",
    )(f)
    return f


def _lease_option(f):
    return click.option(
        "--lease",
        type=click.FloatRange(min=0.5),
        default=None,
        metavar="S",
        help="Seconds the other processes keep this one's link open while they hear "
        "nothing on it (Zenoh's lease; default Zenoh's 10 s). A link cut for less loses "
        "nothing; past it the link is closed and this process is out of the run. Keep a "
        "node's at or below the coordinator's --frame-timeout.",
    )(f)


def _run_option(f):
    return click.option(
        "--run", "run_id", required=True, metavar="RUN", help="Run id (the recorder serves it)."
    )(f)


def _replay_option(f):
    return click.option(
        "--replay",
        "replay",
        type=click.Path(exists=True, dir_okay=False),
        default=None,
        metavar="RUN.mcap",
        help="Replay: use this recording's geometry (and, in the emulator, stream its "
        "interference tape). Give the same file to every process of the run.",
    )(f)


def _timeouts(f):
    return click.option(
        "--frame-timeout",
        type=click.FloatRange(min=0.01),
        default=DEFAULT_FRAME_TIMEOUT_S,
        show_default=True,
        help="Seconds to wait for a silent node in one frame before going on without it.",
    )(f)


@click.command()
@click.option("--id", "node_id", type=click.IntRange(min=0), required=True, help="Node index m.")
@_run_option
@_replay_option
@_bus_options
def node(node_id, run_id, replay, conf, lifeline):
    """One radar node: channel selection (its policy half) and DSP of its IQ."""
    from crn_hil.io.bus import roles

    roles.sigterm_as_interrupt()
    roles.node_main(
        conf,
        run_id=run_id,
        node_id=node_id,
        replay=replay,
        lifeline=lifeline,
    )


@click.command()
@_run_option
@_replay_option
@_bus_options
@_timeouts
@click.option(
    "--startup-timeout",
    type=click.FloatRange(min=0.1),
    default=DEFAULT_STARTUP_TIMEOUT_S,
    show_default=True,
    help="Seconds to wait for every process's liveliness token before frame 0.",
)
@click.option("--realtime", is_flag=True, help="Pace frames at the scenario's frame time.")
@click.option(
    "--wait-for",
    multiple=True,
    metavar="ROLE",
    help="Also wait for this liveliness token (ctl/alive/ROLE) before frame 0 (repeatable).",
)
def coordinator(run_id, replay, conf, lifeline, frame_timeout, startup_timeout, realtime, wait_for):
    """The central coordinator: readiness, lockstep, fusion (EKF), the policy's CC half."""
    from crn_hil.io.bus import roles

    roles.sigterm_as_interrupt()
    roles.coordinator_main(
        conf,
        run_id=run_id,
        replay=replay,
        frame_timeout_s=frame_timeout,
        startup_timeout_s=startup_timeout,
        realtime=realtime,
        wait_for=tuple(wait_for),
        lifeline=lifeline,
    )


@click.command()
@_run_option
@_replay_option
@_bus_options
@_timeouts
def emulator(run_id, replay, conf, lifeline, frame_timeout):
    """The RF front-end emulator: every node's IQ, the interference tape and truth."""
    from crn_hil.io.bus import roles

    roles.sigterm_as_interrupt()
    roles.emulator_main(
        conf,
        run_id=run_id,
        replay=replay,
        frame_timeout_s=frame_timeout,
        lifeline=lifeline,
    )


@click.command()
@scenario_option
@click.option("--policy", default="h-etp", show_default=True, metavar="ID")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@frames_option
@start_time_option
@param_option
@click.option("--run", "run_id", default=None, metavar="RUN", help="Run id (default: derived).")
@click.option(
    "--run-info",
    type=click.Path(exists=True, dir_okay=False),
    default=None,
    help="Run info JSON (as written by crn-hil record) instead of the scenario options.",
)
@interference_options
@click.option("--out", required=True, type=click.Path(dir_okay=False), metavar="FILE.mcap")
@click.option("--force", is_flag=True, help="Overwrite --out if it exists.")
@click.option("--chunk-size", type=click.IntRange(min=1024), default=DEFAULT_CHUNK_SIZE)
@click.option("--compression", type=click.Choice(["zstd", "lz4", "none"]), default="zstd")
@click.option("--no-views", is_flag=True, help="Skip the derived Foxglove /viz/* topics.")
@click.option(
    "--serve",
    "serve_port",
    type=click.IntRange(min=0, max=65535),
    default=None,
    metavar="PORT",
    help="Also serve the recorded topics live to Foxglove (WebSocket on 127.0.0.1:PORT).",
)
@click.option(
    "--nice",
    type=click.IntRange(min=0, max=19),
    default=0,
    show_default=True,
    help="Lower this process's CPU priority by N: the recorder is off the lockstep path, so "
    "on a busy machine the lockstep processes go first and it catches up in their waits.",
)
@_replay_option
@_bus_options
def recorder(
    scenario_spec,
    policy,
    seed,
    frames,
    start_time,
    param_specs,
    run_id,
    run_info,
    interference_paths,
    interference_loop,
    interference_start,
    interference_full_scale,
    out,
    force,
    chunk_size,
    compression,
    no_views,
    serve_port,
    nice,
    replay,
    conf,
    lifeline,
):
    """The recorder: serves the run info, writes every message of the run to FILE.mcap."""
    from crn_hil.io.bus import roles

    roles.sigterm_as_interrupt()
    spec = capture_spec(
        interference_paths, interference_loop, interference_start, interference_full_scale
    )
    if run_info is not None:
        if spec is not None:
            raise CaptureError("--run-info holds the run's interference: drop --interference")
        if start_time is not None:
            raise RecordingError("--run-info holds the run's start time: drop --start-time")
        info = Path(run_info)
    else:
        from crn_hil.app.interference import META_KEY, planned_capture
        from crn_hil.io.log.run_info import make_run_info

        scenario = resolve_scenario(scenario_spec, frames, start_time)
        params = single_policy_params(policy, param_specs)
        info = make_run_info(scenario, seed, policy, params, run_id=run_id, mode="distributed")
        planned = planned_capture(spec, scenario, seed)  # the emulator rebuilds the source
        if planned is not None:
            info.extra[META_KEY] = planned[1]
    roles.recorder_main(
        conf,
        info=info,
        out=Path(out),
        force=force,
        chunk_size=chunk_size,
        compression=compression,
        views_on=not no_views,
        serve_port=serve_port,
        nice=nice,
        replay=replay,
        lifeline=lifeline,
        echo=click.echo,
    )


@click.command()
@click.option(
    "--listen",
    default="tcp/127.0.0.1:7447",
    show_default=True,
    metavar="ENDPOINT",
    help="Where the hub listens (use the machine's LAN address to span machines; "
    "tls/ADDRESS:PORT with the --tls-* options).",
)
@_auth_options
@_lease_option
def hub(listen, creds, lease):
    """A Zenoh router (the hub) for processes started by hand; Ctrl-C stops it."""
    from crn_hil.io.bus import roles

    roles.sigterm_as_interrupt()
    roles.hub_main(roles.BusConf(listen=listen, creds=creds, lease_s=lease), echo=click.echo)


class _BusGroup(click.Group):
    """Like ``crn-hil``'s group (one-line errors, exit 2) but with only the bus commands,
    so a spawned process does not import every other subcommand."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except CrnHilError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(2)
        except KeyboardInterrupt:
            sys.exit(130)


def bus_group() -> click.Group:
    group = _BusGroup(name="crn-hil")
    for cmd in (node, coordinator, emulator, recorder, hub):
        group.add_command(cmd)
    return group
