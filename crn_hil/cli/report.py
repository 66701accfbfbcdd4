"""``crn-hil report``: figures and tables from a study recipe or from summary JSON files.

Options only; the work is ``crn_hil.app.report.make_report`` (recipe mode runs the recipe
with ``crn_hil.app.recipe.run_recipe`` first).
"""

from __future__ import annotations

import shlex
from pathlib import Path

import click

from crn_hil.cli.options import batch_option, cluster_spec, scheduler_options


@click.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option(
    "--out",
    "out_dir",
    required=True,
    type=click.Path(file_okay=False),
    metavar="DIR",
    help="Directory for the figures (PNG), table.md, table.csv and report.md.",
)
@click.option(
    "--settle-frame",
    type=click.IntRange(min=0),
    default=None,
    help="First frame 'after convergence' (default: the recipe's, or 150).",
)
@click.option(
    "--detection-blocks",
    type=click.IntRange(min=1),
    default=None,
    help="Emulated blocks per case for the Pd/Pfa figure (default: the recipe's, or 200).",
)
@click.option(
    "--workers",
    type=click.IntRange(min=0),
    default=None,
    help="Worker processes in recipe mode (0 = one per CPU; default: the recipe's).",
)
@scheduler_options
@click.option(
    "--ship-recordings",
    is_flag=True,
    help="With --scheduler: send each trial's recording to its worker as bytes and bring "
    "the ones made there back into the recordings directory (no shared filesystem needed; "
    "every recording crosses the network, about 170 MB each on the paper scenario). "
    "Without it the workers read and write the recordings directory by its path, which "
    "must then be on a filesystem every machine mounts at the same path (checked).",
)
@batch_option
@click.option("--quiet", is_flag=True, help="No progress bars.")
def report(
    inputs, out_dir, settle_frame, detection_blocks, workers, scheduler, scheduler_timeout,
    ship_recordings, batch, quiet,
):  # fmt: skip
    """Figures and tables from a study recipe (replays/*.toml) or from summary JSON files."""
    from crn_hil.app.report import make_report
    from crn_hil.study.groups import ReportError

    cluster = cluster_spec(
        scheduler, scheduler_timeout, ship_recordings=ship_recordings, quiet=quiet
    )
    if cluster is not None and workers is not None:
        raise ReportError("--workers sets local processes; with --scheduler drop it")

    command = " ".join(["crn-hil report", *map(shlex.quote, inputs), "--out", shlex.quote(out_dir)])
    done = make_report(
        [Path(p) for p in inputs],
        Path(out_dir),
        settle_frame=settle_frame,
        detection_blocks=detection_blocks,
        workers=workers,
        quiet=quiet,
        batch=batch,
        command=command,
        cluster=cluster,
    )
    for line in done.lines():
        click.echo(line)
