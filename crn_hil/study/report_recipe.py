"""Report recipes: a study (``crn_hil.study.recipe`` keys) plus what the report records and adds.

A report recipe is TOML (``replays/paper-study.toml`` is the paper's)::

    scenario = "paper"                    # as in a study file
    policies = ["oracle", "c-etc", "c-etp", "h-etp", "etp", "mc", "random"]
    trials = 30
    seed = 0
    frames = 700
    recordings = "../runs/paper-study"    # directory (relative to this file): trial t is
                                          # trial-<t>.mcap; existing ones are reused
    record_policy = "h-etp"               # the policy run while recording
    settle_frame = 150                    # "after convergence" starts here
    workers = 2                           # processes (0 = one per CPU)

    [params.h-etp]                        # per-policy parameters, as in a study file
    feedback_period = 1

    [tradeoff]                            # the policy at other parameter values
    policy = "h-etp"
    param = "feedback_period"
    values = [2, 5, 10, 25]
    trials = 30                           # the first n trials' recordings

    [long_run]                            # in-process, synthesised interference
    scenario = "loop"                     # as the top-level key (default: the study's);
    policies = ["mc", "h-etp", "random"]  # its target path must stay in range for
    frames = 3500                         # `frames` (default: the scenario's own)
    trials = 3

    [no_ordering]                         # in-process, synthesised interference
    scenario = "no-ordering"
    policies = ["oracle", "c-etc", "c-etp", "h-etp", "etp", "random"]
    trials = 10

    [detection]
    blocks = 300                          # emulated blocks per case (with and without target)

Pure module: loading and validation; errors name the file, the key and the fix.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from crn_hil.errors import ScenarioError
from crn_hil.policies import get_spec, resolve_params
from crn_hil.scenario import Scenario
from crn_hil.scenario_files import read_toml
from crn_hil.study.recipe import KEYS as STUDY_KEYS
from crn_hil.study.recipe import Study, StudyError, _scenario, study_from_dict

REPORT_KEYS = ("recordings", "record_policy", "settle_frame", "workers")
SECTIONS = {
    "tradeoff": ("policy", "param", "values", "trials"),
    "long_run": ("scenario", "policies", "frames", "trials"),
    "no_ordering": ("scenario", "policies", "trials", "frames"),
    "detection": ("blocks",),
}
DEFAULT_DETECTION_BLOCKS = 200


class RecipeError(StudyError):
    """A report recipe is invalid."""


@dataclass(frozen=True)
class Tradeoff:
    policy: str
    param: str
    values: tuple[Any, ...]
    trials: int


@dataclass(frozen=True)
class LongRun:
    scenario: Scenario  # with the long run's frame count
    policies: tuple[str, ...]
    trials: int

    @property
    def frames(self) -> int:
        return self.scenario.run.frames


@dataclass(frozen=True)
class NoOrdering:
    scenario: Scenario
    policies: tuple[str, ...]
    trials: int


@dataclass(frozen=True)
class Recipe:
    path: Path
    study: Study
    recordings: Path | None
    record_policy: str
    settle_frame: int
    workers: int
    tradeoff: Tradeoff | None
    long_run: LongRun | None
    no_ordering: NoOrdering | None
    detection_blocks: int


def _int(path: Path, key: str, value: Any, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise RecipeError(f"{path}: {key} = {value!r}: expected a whole number >= {lo}")
    return value


def _policies(path: Path, key: str, value: Any) -> tuple[str, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(p, str) for p in value):
        raise RecipeError(f"{path}: {key} must be a non-empty list of policy ids")
    for pid in value:
        get_spec(pid)
    return tuple(value)


def _section(path: Path, data: dict[str, Any], name: str) -> dict[str, Any] | None:
    sec = data.get(name)
    if sec is None:
        return None
    if not isinstance(sec, dict):
        raise RecipeError(f"{path}: [{name}] must be a table")
    unknown = [k for k in sec if k not in SECTIONS[name]]
    if unknown:
        raise RecipeError(
            f"{path}: unknown key {unknown[0]!r} in [{name}]; allowed: {', '.join(SECTIONS[name])}"
        )
    return sec


def _long_run(path: Path, sec: dict[str, Any], study: Study) -> LongRun:
    """``[long_run]``: its scenario (default the study's) run for its frames (default the
    scenario's own), checked here so a path that leaves the nodes' range fails at once."""
    if "scenario" in sec:
        scen, spec = _scenario(path, sec["scenario"])
    else:
        scen, spec = study.scenario, study.scenario.name
    if "frames" in sec:
        frames = _int(path, "[long_run] frames", sec["frames"], 1)
        try:
            scen = scen.with_frames(frames)
        except ScenarioError as exc:
            raise RecipeError(
                f"{path}: [long_run] frames = {frames} on scenario {spec!r} (set [long_run] "
                f'scenario = "loop" for a path that stays in range): {exc}'
            ) from None
    return LongRun(
        scen,
        _policies(path, "[long_run] policies", sec.get("policies", ["mc"])),
        _int(path, "[long_run] trials", sec.get("trials", 3), 1),
    )


def recipe_from_dict(data: dict[str, Any], path: str | Path) -> Recipe:
    path = Path(path)
    allowed = (*STUDY_KEYS, *REPORT_KEYS, *SECTIONS)
    unknown = [k for k in data if k not in allowed]
    if unknown:
        raise RecipeError(f"{path}: unknown key {unknown[0]!r}; allowed keys: {', '.join(allowed)}")
    study = study_from_dict({k: v for k, v in data.items() if k in STUDY_KEYS}, path)
    rec = data.get("recordings")
    if rec is not None and (not isinstance(rec, str) or not rec):
        raise RecipeError(f"{path}: recordings = {rec!r}: expected a directory path")
    record_policy = data.get("record_policy", study.policies[0])
    if not isinstance(record_policy, str):
        raise RecipeError(f"{path}: record_policy = {record_policy!r}: expected a policy id")
    get_spec(record_policy)
    settle = _int(path, "settle_frame", data.get("settle_frame", 150), 0)
    workers = _int(path, "workers", data.get("workers", 1), 0)

    tradeoff = None
    if (sec := _section(path, data, "tradeoff")) is not None:
        pid = sec.get("policy", "h-etp")
        get_spec(pid)
        param = sec.get("param", "feedback_period")
        values = sec.get("values")
        if not isinstance(values, list) or not values:
            raise RecipeError(f"{path}: [tradeoff] values must be a non-empty list")
        for v in values:
            resolve_params(pid, {param: v})
        trials = _int(path, "[tradeoff] trials", sec.get("trials", study.trials), 1)
        if trials > study.trials:
            raise RecipeError(
                f"{path}: [tradeoff] trials = {trials} exceeds the study's trials "
                f"({study.trials}); the trade-off replays the study's recordings"
            )
        tradeoff = Tradeoff(pid, param, tuple(values), trials)

    long_run = None
    if (sec := _section(path, data, "long_run")) is not None:
        long_run = _long_run(path, sec, study)

    no_ordering = None
    if (sec := _section(path, data, "no_ordering")) is not None:
        scen, _ = _scenario(path, sec.get("scenario", "no-ordering"))
        if "frames" in sec:
            scen = scen.with_frames(_int(path, "[no_ordering] frames", sec["frames"], 1))
        else:
            scen = scen.with_frames(study.scenario.run.frames)
        no_ordering = NoOrdering(
            scen,
            _policies(path, "[no_ordering] policies", sec.get("policies", list(study.policies))),
            _int(path, "[no_ordering] trials", sec.get("trials", study.trials), 1),
        )

    blocks = DEFAULT_DETECTION_BLOCKS
    if (sec := _section(path, data, "detection")) is not None:
        blocks = _int(path, "[detection] blocks", sec.get("blocks", blocks), 1)
    return Recipe(
        path=path,
        study=study,
        recordings=(path.parent / rec) if rec is not None else None,
        record_policy=record_policy,
        settle_frame=settle,
        workers=workers,
        tradeoff=tradeoff,
        long_run=long_run,
        no_ordering=no_ordering,
        detection_blocks=blocks,
    )


def load_recipe(path: str | Path) -> Recipe:
    path = Path(path)
    data = read_toml(path, "recipe", RecipeError)
    return recipe_from_dict(data, path)
