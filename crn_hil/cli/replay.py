"""``crn-hil replay RUN.mcap --policy ID|all``: policies on a recording's interference."""

from __future__ import annotations

import time

import click

from crn_hil.app.replay import BUSES, plan_replay, replay_source, run_plan
from crn_hil.cli.options import batch_option, param_option, parse_params, workers_option
from crn_hil.errors import TransportError


@click.command()
@click.argument("recording", type=click.Path(dir_okay=False), metavar="RUN.mcap")
@click.option(
    "--policy",
    "policies",
    multiple=True,
    metavar="ID",
    help="Policy to replay (repeatable; 'all' = every registered policy). "
    "Default: the recorded policy.",
)
@click.option(
    "--seed",
    type=click.IntRange(min=0),
    default=None,
    help="Seed for noise, echo phase, collisions and policy draws (default: the recorded "
    "seed). The interference is always the recorded tape.",
)
@click.option(
    "--frames",
    type=click.IntRange(min=1),
    default=None,
    help="Replay only the first FRAMES frames (default: every frame of the tape).",
)
@param_option
@click.option(
    "--out",
    type=click.Path(dir_okay=False),
    default=None,
    metavar="REPLAY.mcap",
    help="Write the replay as a full log (same format as a recording). With several "
    "policies, one file per policy named after REPLAY with the policy id before the "
    "suffix: --out r.mcap --policy all writes r-oracle.mcap, r-c-etc.mcap, ... .",
)
@click.option("--force", is_flag=True, help="Overwrite existing --out and --summary-json files.")
@click.option(
    "--summary-json",
    type=click.Path(dir_okay=False),
    default=None,
    help="Write the summary JSON (same format as `crn-hil simulate`, plus a 'replay' key; "
    "refuses to overwrite an existing file without --force).",
)
@click.option(
    "--bus",
    type=click.Choice(BUSES),
    default="inproc",
    show_default=True,
    help="inproc: every actor in this process. zenoh: the distributed processes (as "
    "`crn-hil record`) on loopback, one process group per policy; the same bytes.",
)
@click.option(
    "--views/--no-views",
    default=None,
    help="Write the derived Foxglove /viz/* topics to --out (default: as the recording).",
)
@batch_option
@workers_option
@click.option("--quiet", is_flag=True, help="No progress bar.")
def replay(
    recording,
    policies,
    seed,
    frames,
    param_specs,
    out,
    force,
    summary_json,
    bus,
    views,
    batch,
    workers,
    quiet,
):
    """Replay channel-selection policies on the interference recorded in RUN.mcap.

    Uses the recording's scenario, geometry, seed and tape (the interference is never
    re-synthesised), runs each policy through the same node and coordinator code, and
    prints a comparison table. The same file, policy and seed give the same bytes."""
    from crn_hil.app.pool import progress_bar
    from crn_hil.run.summary import build_summary, write_summary
    from crn_hil.study.tables import POLICY_HEADERS, format_table, policy_rows

    if batch is not None and bus == "zenoh":
        raise TransportError(
            "--batch steps the policies together in this process; with --bus zenoh each "
            "policy runs as its own process group: leave out --batch (or --bus)"
        )
    if workers is not None and bus == "zenoh":
        raise TransportError(
            "--workers splits the policies over local processes; with --bus zenoh each "
            "policy runs as its own process group: leave out --workers (or --bus)"
        )
    t_open = time.perf_counter()
    plan = plan_replay(
        recording,
        list(policies) or [_recorded_policy(recording)],
        seed=seed,
        frames=frames,
        params=parse_params(param_specs),
        out=out,
        force=force,
        bus=bus,
        views=views,
        summary_json=summary_json,
    )
    for note in plan.notes():
        click.echo(note, err=True)
    total = len(plan.policies) * plan.frames
    t0 = time.perf_counter()
    with progress_bar(total, "frame", "replay", quiet) as bar:
        results = run_plan(plan, progress=bar.update, batch=batch, workers=workers)
    wall = time.perf_counter() - t0
    summary = build_summary(plan.scenario, plan.seed, results)
    summary["replay"] = replay_source(plan)
    if summary_json:
        write_summary(summary_json, summary)
    info = plan.log.info
    sc = plan.scenario
    click.echo(
        f"replayed {plan.frames} frames of {recording} (recorded: {info.policy}, seed "
        f"{info.seed}; {sc.network.nodes} nodes, {sc.channels.count} channels) with seed "
        f"{plan.seed}: {len(results)} polic{'y' if len(results) == 1 else 'ies'} in "
        f"{wall:.1f} s ({total / wall:.1f} frames/s, "
        f"{total * sc.frame_s / wall:.1f}x real time; opening {t0 - t_open:.2f} s)"
    )
    click.echo(format_table(POLICY_HEADERS, policy_rows(summary["runs"])))
    for pid, p in plan.outputs.items():
        click.echo(f"{pid}: log written to {p}")
    if summary_json:
        click.echo(f"summary written to {summary_json}")


def _recorded_policy(recording: str) -> str:
    from crn_hil.io.log.reader import open_run_log

    return open_run_log(recording).info.policy
