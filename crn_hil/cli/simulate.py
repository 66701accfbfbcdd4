"""``crn-hil simulate``: trials in-process (no bus, no recording) and a summary table.

Options only; the work is ``crn_hil.app.simulate``.
"""

from __future__ import annotations

import click
from click.core import ParameterSource

from crn_hil.cli.options import (
    batch_option,
    capture_spec,
    cluster_spec,
    frames_option,
    interference_options,
    param_option,
    parse_params,
    resolve_scenario,
    scenario_file,
    scenario_option,
    scheduler_options,
    workers_option,
)
from crn_hil.errors import SchedulerError


@click.command()
@scenario_option
@click.option(
    "--policy",
    "policies",
    multiple=True,
    metavar="ID",
    help="Policy id (repeatable; 'all' = every registered policy). Default: all.",
)
@click.option("--trials", type=click.IntRange(min=1), default=1, show_default=True)
@click.option(
    "--seed",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Base seed; trial t uses seed + t.",
)
@frames_option
@param_option
@interference_options
@click.option(
    "--study",
    "study_file",
    type=click.Path(dir_okay=False),
    default=None,
    help="Run a study recipe (TOML: scenario, policies, trials, seed, frames, params), "
    "e.g. replays/paper.toml; --trials/--seed/--frames/--param override it.",
)
@click.option(
    "--summary-json",
    type=click.Path(dir_okay=False),
    default=None,
    help="Write the summary JSON here (keys documented in the README; refuses to overwrite "
    "an existing file without --force).",
)
@click.option("--force", is_flag=True, help="Overwrite --summary-json if it exists.")
@scheduler_options
@click.option(
    "--runs-per-task",
    type=click.IntRange(min=1),
    default=None,
    metavar="N",
    help="With --scheduler: runs in one Dask task (consecutive runs of the study's order; "
    "default: about four tasks per worker thread).",
)
@batch_option
@workers_option
@click.option("--quiet", is_flag=True, help="No progress bar.")
@click.pass_context
def simulate(
    ctx, scenario_spec, policies, trials, seed, frames, param_specs, interference_paths,
    interference_loop, interference_start, interference_full_scale, study_file, summary_json,
    force, scheduler, scheduler_timeout, runs_per_task, batch, workers, quiet,
):  # fmt: skip
    """Run trials of one or more policies in this process and print a comparison table."""
    from crn_hil.app.pool import progress_bar
    from crn_hil.app.simulate import (
        plan_simulation,
        plan_study,
        refuse_study_with,
        run_simulation,
        summary_lines,
    )

    spec = capture_spec(
        interference_paths, interference_loop, interference_start, interference_full_scale
    )
    cluster = cluster_spec(scheduler, scheduler_timeout, runs_per_task=runs_per_task, quiet=quiet)
    if cluster is not None and workers is not None:
        raise SchedulerError("--workers sets local processes; with --scheduler drop it")
    if study_file is not None:
        refuse_study_with(scenario_spec, policies, spec)
        given = ParameterSource.COMMANDLINE
        sim = plan_study(
            study_file,
            frames=frames,
            trials=trials if ctx.get_parameter_source("trials") == given else None,
            seed=seed if ctx.get_parameter_source("seed") == given else None,
            params=parse_params(param_specs),
            summary_json=summary_json,
            force=force,
        )
    else:
        scenario = resolve_scenario(scenario_spec, frames)
        params = parse_params(param_specs)
        sim = plan_simulation(
            scenario, policies, trials, seed, params, summary_json, spec, force=force,
            inputs=[scenario_file(scenario_spec)],
        )  # fmt: skip
    total = len(sim.policies) * sim.trials * sim.scenario.run.frames
    with progress_bar(total, "frame", "simulate", quiet) as bar:
        summary = run_simulation(
            sim, progress=bar.update, cluster=cluster, batch=batch, workers=workers
        )
    for line in summary_lines(sim, summary):
        click.echo(line)
