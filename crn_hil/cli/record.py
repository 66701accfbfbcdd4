"""``crn-hil record``: run one trial and write everything to one MCAP file.

Options only; the work is ``crn_hil.app.record``: by default distributed, every actor its
own OS process over Zenoh on loopback; ``--inproc``: the engine with a recording observer
in this process. Both write the same messages (same bytes).
"""

from __future__ import annotations

import signal
from pathlib import Path

import click

from crn_hil.cli.options import (
    capture_spec,
    frame_bar,
    frames_option,
    interference_options,
    param_option,
    resolve_scenario,
    scenario_file,
    scenario_option,
    single_policy_params,
    start_time_option,
)
from crn_hil.errors import RecordingError
from crn_hil.files import part_path
from crn_hil.io.log import DEFAULT_CHUNK_SIZE

DEFAULT_POLICY = "h-etp"


def _interrupt(signum, frame):
    raise KeyboardInterrupt


@click.command()
@scenario_option
@click.option(
    "--policy",
    default=DEFAULT_POLICY,
    show_default=True,
    metavar="ID",
    help="Channel-selection policy to run.",
)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@frames_option
@start_time_option
@param_option
@interference_options
@click.option(
    "--out",
    "out",
    required=True,
    type=click.Path(dir_okay=False),
    metavar="FILE.mcap",
    help="Recording to write (refuses to overwrite an existing file without --force).",
)
@click.option("--force", is_flag=True, help="Overwrite --out and --summary-json if they exist.")
@click.option(
    "--summary-json",
    type=click.Path(dir_okay=False),
    default=None,
    help="Also write the summary JSON (same keys as `crn-hil simulate`; refuses to overwrite "
    "an existing file without --force).",
)
@click.option(
    "--chunk-size",
    type=click.IntRange(min=1024),
    default=DEFAULT_CHUNK_SIZE,
    show_default=True,
    help="MCAP chunk size (uncompressed bytes): a killed recording loses at most one chunk.",
)
@click.option(
    "--compression",
    type=click.Choice(["zstd", "lz4", "none"]),
    default="zstd",
    show_default=True,
)
@click.option("--no-views", is_flag=True, help="Skip the derived Foxglove /viz/* topics.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@click.option(
    "--inproc", is_flag=True, help="Run every actor in this process (no Zenoh, no processes)."
)
@click.option(
    "--realtime",
    is_flag=True,
    help="Distributed: pace frames at the scenario frame time (52.4288 ms by default); the "
    "recording's crn-hil.bus metadata counts the frames that missed their deadline.",
)
@click.option(
    "--listen",
    default=None,
    metavar="ENDPOINT",
    help="Distributed: where the hub listens (default a Unix socket in the run's private "
    "directory; tcp/HOST:PORT: a port, still closed to sessions without the run's password).",
)
@click.option(
    "--frame-timeout",
    type=click.FloatRange(min=0.01),
    default=10.0,
    show_default=True,
    help="Distributed: seconds to wait for a silent node before the frame goes on without it.",
)
@click.option(
    "--start",
    "start_method",
    type=click.Choice(["forkserver", "subprocess"]),
    default="forkserver",
    show_default=True,
    help="Distributed: how the processes start. forkserver: forked from one exec'd server "
    "that preloads the modules (fast; it never opens a Zenoh session); subprocess: each a "
    "fresh `python -m crn_hil.cli ...` (seconds of imports each).",
)
@click.option(
    "--serve",
    "serve_port",
    type=click.IntRange(min=1, max=65535),
    default=None,
    metavar="PORT",
    help="Distributed: serve the recorded topics live to Foxglove on ws://127.0.0.1:PORT "
    "during the run (e.g. 8765).",
)
def record(
    scenario_spec,
    policy,
    seed,
    frames,
    start_time,
    param_specs,
    interference_paths,
    interference_loop,
    interference_start,
    interference_full_scale,
    out,
    force,
    summary_json,
    chunk_size,
    compression,
    no_views,
    quiet,
    inproc,
    realtime,
    listen,
    frame_timeout,
    start_method,
    serve_port,
):
    """Run one trial of a policy and record every message to FILE.mcap (opens in Foxglove)."""
    if not inproc and start_method == "forkserver":
        # the server's imports (NumPy, SciPy, Zenoh, the roles) run on the other core
        # while this process imports its own and plans the run
        from crn_hil.io.bus.group import forkserver_running

        forkserver_running()
    from crn_hil.app.record import (
        BusOptions,
        LogOptions,
        check_out_path,
        record_inproc,
        record_over_bus,
    )

    scenario = resolve_scenario(scenario_spec, frames, start_time)
    params = single_policy_params(policy, param_specs)
    out_path = Path(out)
    spec = capture_spec(
        interference_paths, interference_loop, interference_start, interference_full_scale
    )
    inputs = [scenario_file(scenario_spec), *(spec.input_files() if spec else ())]
    check_out_path(out_path, force, summary_json, inputs)
    log = LogOptions(force, chunk_size, compression, views_on=not no_views)
    trial = dict(
        scenario=scenario, policy=policy, seed=seed, params=params, out=out_path,
        interference=spec,
    )  # fmt: skip
    progress = frame_bar("record", quiet)
    if inproc:
        if realtime or serve_port is not None:
            raise RecordingError(
                "--realtime and --serve are for the distributed run; drop --inproc (or them)"
            )
        done = record_inproc(**trial, log=log, summary_json=summary_json, progress=progress)
    else:
        bus = BusOptions(realtime, listen, frame_timeout, start_method, serve_port)
        signal.signal(signal.SIGTERM, _interrupt)  # stop the group as Ctrl-C does: exit 130
        try:
            done = record_over_bus(
                **trial, log=log, bus=bus, summary_json=summary_json, progress=progress,
                notify=lambda note: click.echo(note, err=True),
            )  # fmt: skip
        except KeyboardInterrupt:
            kept = part_path(out_path) if part_path(out_path).exists() else out_path
            click.echo(
                f"interrupted: {kept} holds the frames recorded so far "
                f"(check it with crn-hil info {kept})",
                err=True,
            )
            raise SystemExit(130) from None
    for line in done.lines():
        click.echo(line)
    if summary_json:
        click.echo(f"summary written to {summary_json}")
