"""Options shared by several subcommands."""

from __future__ import annotations

import contextlib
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


def resolve_scenario(spec: str | None, frames: int | None) -> Scenario:
    """The scenario ``--scenario`` names (a note on stderr if a local file could be meant)."""
    from crn_hil.scenario import Scenario, load_scenario, profile_shadows, resolve_scenario_path

    scenario = Scenario() if spec is None else load_scenario(spec)
    for path in [] if spec is None else profile_shadows(spec):
        click.echo(
            f"note: --scenario {spec} is the shipped profile {resolve_scenario_path(spec)}, "
            f"not the file {path}; pass --scenario ./{path} to use that file",
            err=True,
        )
    return scenario.with_frames(frames) if frames is not None else scenario


def scenario_file(spec: str | None) -> Path | None:
    """The file ``--scenario`` reads (None for the built-in default), for output checks."""
    if spec is None:
        return None
    from crn_hil.scenario import resolve_scenario_path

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
    bar of ``total`` frames (none with ``quiet``) and yields its update function."""

    @contextlib.contextmanager
    def opener(total: int) -> Iterator[Callable[[int], Any]]:
        from tqdm import tqdm

        with tqdm(total=total, unit="frame", disable=quiet, desc=desc, leave=False) as bar:
            yield bar.update

    return opener
