"""``crn-hil report``: figures and tables from a study recipe or from summary JSON files.

Options only; the work is ``crn_hil.app.report.make_report`` (recipe mode runs the recipe
with ``crn_hil.app.recipe.run_recipe`` first).
"""

from __future__ import annotations

import shlex
from pathlib import Path

import click

from crn_hil.cli.options import batch_option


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
@batch_option
@click.option("--quiet", is_flag=True, help="No progress bars.")
def report(inputs, out_dir, settle_frame, detection_blocks, workers, batch, quiet):
    """Figures and tables from a study recipe (replays/*.toml) or from summary JSON files."""
    from crn_hil.app.report import make_report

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
    )
    for line in done.lines():
        click.echo(line)
