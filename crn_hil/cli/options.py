"""Options shared by several subcommands."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from crn_hil.errors import CaptureError, PolicyError, ScenarioError

if TYPE_CHECKING:
    from crn_hil.rf.capture_spec import CaptureSpec
    from crn_hil.scenario import Scenario

scenario_option = click.option(
    "--scenario",
    "scenario_spec",
    default=None,
    metavar="FILE|PROFILE",
    help="Scenario TOML file, or the name of a shipped profile (paper, quick, no-ordering: "
    "the files in the repository's recorders/); a bare name always means the profile, a "
    "path (./paper.toml) the file. Default: the built-in default scenario (the paper's, "
    "5 nodes, 8 channels, 700 frames).",
)
frames_option = click.option(
    "--frames",
    type=click.IntRange(min=1),
    default=None,
    help="Override the scenario's frame count.",
)
batch_option = click.option(
    "--batch",
    type=click.IntRange(min=1),
    default=None,
    metavar="N",
    help="Runs stepped together in one batched engine (each run's result is the same "
    "bytes as alone). Default: as many as fit in 512 MiB (every run, on the paper "
    "profile); 1 = one run after the other.",
)
workers_option = click.option(
    "--workers",
    type=click.IntRange(min=0),
    default=None,
    metavar="N",
    help="Local worker processes: the runs are cut into N contiguous groups, each run "
    "in its own process (in the batched engine, --batch at a time). Default (or 0): one "
    "per CPU this process may use, at most one per run (for replay: one per policy); "
    "1 = everything in this process. Each worker holds its own batch (--batch's memory "
    "bound applies per worker), so peak memory grows with N. The same bytes whatever N.",
)
start_time_option = click.option(
    "--start-time",
    default=None,
    metavar="UTC",
    help="When frame 0 starts, ISO 8601 UTC (e.g. 2025-06-01T12:00:00Z): the recording's log "
    "times are Unix-epoch ns from it. Default: the scenario's [run] start_time "
    "(2024-01-01T00:00:00Z unless the file sets it), never the wall clock.",
)
param_option = click.option(
    "--param",
    "param_specs",
    multiple=True,
    metavar="POLICY.KEY=VALUE",
    help="Policy parameter, e.g. h-etp.feedback_period=5 (repeatable).",
)


def interference_options(command: Callable) -> Callable:
    """``--interference CAPTURE`` (repeatable), ``--interference-loop``, ``-start``,
    ``-full-scale``: a SigMF capture as the interference tape (``capture_spec`` reads them)."""
    options = [
        click.option(
            "--interference",
            "interference_paths",
            multiple=True,
            metavar="CAPTURE.sigmf-meta",
            help="Use a SigMF capture as the interference tape instead of synthesising it: "
            "one wideband capture holding every channel, or one per channel (repeat the "
            "option, or give a .sigmf-collection). See docs/sigmf.md.",
        ),
        click.option(
            "--interference-loop",
            is_flag=True,
            help="Loop the capture when the run has more frames than it holds (otherwise a "
            "short capture is refused).",
        ),
        click.option(
            "--interference-start",
            type=click.FloatRange(min=0),
            default=None,
            metavar="SECONDS",
            help="Skip this much of the capture before frame 0 (default 0).",
        ),
        click.option(
            "--interference-full-scale",
            type=float,
            default=None,
            metavar="DBW",
            help="Absolute calibration: a full-scale sample is DBW at the antenna (default: "
            "calibrate to the scenario's median SINR, like the synthesised tape).",
        ),
    ]
    for option in reversed(options):
        command = option(command)
    return command


def capture_spec(
    paths: tuple[str, ...], loop: bool, start_s: float | None, full_scale_dbw: float | None
) -> CaptureSpec | None:
    """The ``interference_options`` as a spec (None without ``--interference``)."""
    if not paths:
        if loop or start_s is not None or full_scale_dbw is not None:
            raise CaptureError(
                "--interference-loop/-start/-full-scale go with --interference CAPTURE; "
                "name the capture"
            )
        return None
    from crn_hil.rf.capture_spec import CaptureSpec

    return CaptureSpec(tuple(paths), loop, start_s or 0.0, full_scale_dbw)


def resolve_scenario(
    spec: str | None, frames: int | None, start_time: str | None = None
) -> Scenario:
    """The scenario ``--scenario`` names (a note on stderr if a local file could be meant),
    with ``--frames`` and ``--start-time`` when given."""
    from crn_hil.scenario import Scenario
    from crn_hil.scenario_files import load_scenario, profile_shadows, resolve_scenario_path

    scenario = Scenario() if spec is None else load_scenario(spec)
    for path in [] if spec is None else profile_shadows(spec):
        click.echo(
            f"note: --scenario {spec} is the shipped profile {resolve_scenario_path(spec)}, "
            f"not the file {path}; pass --scenario ./{path} to use that file",
            err=True,
        )
    if start_time is not None:
        scenario = scenario.with_start_time(start_time)
    return scenario.with_frames(frames) if frames is not None else scenario


def scenario_file(spec: str | None) -> Path | None:
    """The file ``--scenario`` reads (None for the built-in default), for output checks."""
    if spec is None:
        return None
    from crn_hil.scenario_files import resolve_scenario_path

    try:
        return resolve_scenario_path(spec)
    except ScenarioError:
        return None  # reported when the scenario is loaded


def parse_params(specs: tuple[str, ...]) -> dict[str, dict[str, Any]]:
    """``("h-etp.feedback_period=5",)`` -> ``{"h-etp": {"feedback_period": "5"}}``."""
    out: dict[str, dict[str, Any]] = {}
    for spec in specs:
        key, sep, value = spec.partition("=")
        policy, dot, name = key.partition(".")
        if not sep or not dot or not policy or not name:
            raise PolicyError(
                f"--param {spec!r}: expected POLICY.KEY=VALUE, e.g. h-etp.feedback_period=5"
            )
        out.setdefault(policy, {})[name] = value
    return out


def single_policy_params(policy: str, specs: tuple[str, ...]) -> dict[str, Any]:
    """The resolved parameters of ``policy`` from ``--param`` options naming only it."""
    from crn_hil.policies import get_spec, resolve_params

    get_spec(policy)
    given = parse_params(specs)
    for pid in given:
        if pid != policy:
            raise PolicyError(f"--param {pid}.*: only parameters of --policy {policy} apply")
    return resolve_params(policy, given.get(policy))


def frame_bar(desc: str, quiet: bool) -> Callable[[int], contextlib.AbstractContextManager]:
    """A progress-bar opener for ``crn_hil.app`` functions: ``opener(total)`` shows a tqdm
    bar of ``total`` frames (none with ``quiet``) and yields its update function (the
    commands' bar, ``crn_hil.app.pool.progress_bar``: it starts no thread)."""

    @contextlib.contextmanager
    def opener(total: int) -> Iterator[Callable[[int], Any]]:
        from crn_hil.app.pool import progress_bar

        with progress_bar(total, "frame", desc, quiet) as bar:
            yield bar.update

    return opener


def scheduler_options(command: Callable) -> Callable:
    """``--scheduler ADDRESS`` and ``--scheduler-timeout``: a study's runs on a Dask cluster
    (``cluster_spec`` reads them)."""
    options = [
        click.option(
            "--scheduler",
            "scheduler",
            default=None,
            metavar="ADDRESS",
            help="Run the study's runs on the Dask scheduler at ADDRESS (tcp://HOST:8786; "
            "start it with `dask scheduler --host HOST` and `dask worker tcp://HOST:8786` on "
            "each machine; needs pip install 'crn-hil[dask]' and the same crn-hil on every "
            "worker). The outputs are the local run's, byte for byte. SigMF captures are read "
            "by path on the workers: the same path on every machine. See docs/report.md.",
        ),
        click.option(
            "--scheduler-timeout",
            type=click.FloatRange(min=0, min_open=True),
            default=10.0,
            show_default=True,
            metavar="SECONDS",
            help="With --scheduler: how long to wait for the scheduler and its first worker.",
        ),
    ]
    for option in reversed(options):
        command = option(command)
    return command


def cluster_spec(
    scheduler: str | None,
    timeout_s: float,
    *,
    ship_recordings: bool = False,
    runs_per_task: int | None = None,
    quiet: bool = False,
):
    """The ``scheduler_options`` as a ``ClusterSpec`` (None without ``--scheduler``; the
    options that need it are refused without it)."""
    if scheduler is None:
        given = [o for o, v in [("--ship-recordings", ship_recordings),
                                ("--runs-per-task", runs_per_task)] if v]  # fmt: skip
        if given:
            raise PolicyError(f"{given[0]} goes with --scheduler ADDRESS; give the scheduler")
        return None
    from tqdm import tqdm

    from crn_hil.app.cluster import check_address  # Dask missing: its error, before any work
    from crn_hil.app.cluster_tasks import ClusterSpec

    check_address(scheduler)

    def note(line: str) -> None:
        tqdm.write(line, file=sys.stderr)  # above a progress bar, not into it

    return ClusterSpec(
        scheduler, timeout_s, ship_recordings, runs_per_task, None if quiet else note
    )
