"""Study recipes: which scenario, policies, trials, seed, frames and policy parameters.

A study file is TOML (``replays/paper.toml`` is the paper's)::

    scenario = "paper"          # profile name, or a scenario TOML path (relative to this file)
    policies = ["oracle", "c-etc", "c-etp", "h-etp", "etp", "mc", "random"]
    trials = 30                 # Monte Carlo trials; trial t uses seed + t
    seed = 0
    frames = 700                # optional: override the scenario's frame count
    summary_json = "paper-summary.json"   # optional: where `simulate --study` writes

    [params.h-etp]              # optional: per-policy parameters (defaults otherwise)
    feedback_period = 1

    # optional: a SigMF capture as the interference (path relative to this file), or a
    # list (one capture per channel), or a table: captures, loop, start_s, full_scale_dbw
    interference = "band.sigmf-meta"

Pure module: loading and validation only; errors say what is wrong and how to fix it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from crn_hil.errors import CrnHilError
from crn_hil.policies import get_spec, resolve_params
from crn_hil.rf.capture_spec import CaptureSpec, spec_from_value
from crn_hil.scenario import Scenario
from crn_hil.scenario_files import load_scenario, read_toml

KEYS = (
    "scenario", "policies", "trials", "seed", "frames", "summary_json", "params", "interference",
)  # fmt: skip


class StudyError(CrnHilError):
    """A study file or value is invalid."""


@dataclass(frozen=True)
class Study:
    name: str
    scenario: Scenario
    scenario_spec: str
    policies: tuple[str, ...]
    trials: int
    seed: int
    params: dict[str, dict[str, Any]] = field(default_factory=dict)
    summary_json: str | None = None
    interference: CaptureSpec | None = None  # paths relative to the study file's directory

    def to_dict(self) -> dict[str, Any]:
        """The resolved recipe (every policy's parameters with defaults filled in)."""
        extra = {} if self.interference is None else {"interference": self.interference.to_dict()}
        return extra | {
            "name": self.name,
            "scenario": self.scenario_spec,
            "policies": list(self.policies),
            "trials": self.trials,
            "seed": self.seed,
            "frames": self.scenario.run.frames,
            "params": {p: resolve_params(p, self.params.get(p)) for p in self.policies},
        }


def _int(path: Path, key: str, value: Any, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise StudyError(f"{path}: {key} = {value!r}: expected a whole number >= {lo}")
    return value


def _scenario(path: Path, spec: Any) -> tuple[Scenario, str]:
    if not isinstance(spec, str) or not spec:
        raise StudyError(
            f"{path}: scenario = {spec!r}: expected a profile name (paper, quick, "
            "no-ordering) or a scenario TOML path"
        )
    local = path.parent / spec
    if local.suffix == ".toml" and local.exists():
        return load_scenario(local), spec
    return load_scenario(spec), spec


def study_from_dict(data: dict[str, Any], path: Path, name: str | None = None) -> Study:
    path = Path(path)
    unknown = [k for k in data if k not in KEYS]
    if unknown:
        raise StudyError(f"{path}: unknown key {unknown[0]!r}; allowed keys: {', '.join(KEYS)}")
    if "scenario" not in data or "policies" not in data:
        raise StudyError(f"{path}: needs at least `scenario = ...` and `policies = [...]`")
    scenario, spec = _scenario(path, data["scenario"])
    policies = data["policies"]
    if (
        not isinstance(policies, list)
        or not policies
        or not all(isinstance(p, str) for p in policies)
    ):
        raise StudyError(f"{path}: policies must be a non-empty list of policy ids")
    if len(set(policies)) != len(policies):
        raise StudyError(f"{path}: policies lists a policy twice: {policies}")
    for pid in policies:
        get_spec(pid)
    if "frames" in data:
        scenario = scenario.with_frames(_int(path, "frames", data["frames"], 1))
    params = data.get("params", {})
    if not isinstance(params, dict) or not all(isinstance(v, dict) for v in params.values()):
        raise StudyError(f"{path}: [params.<policy>] tables expected, e.g. [params.h-etp]")
    for pid, values in params.items():
        if pid not in policies:
            raise StudyError(f"{path}: [params.{pid}] is for a policy not in `policies`")
        resolve_params(pid, values)
    out = data.get("summary_json")
    if out is not None and not isinstance(out, str):
        raise StudyError(f"{path}: summary_json = {out!r}: expected a file name")
    inter = data.get("interference")
    if inter is not None:
        inter = spec_from_value(inter, str(path)).relative_to(path.parent)
    return Study(
        name=name or path.stem,
        scenario=scenario,
        scenario_spec=spec,
        policies=tuple(policies),
        trials=_int(path, "trials", data.get("trials", 1), 1),
        seed=_int(path, "seed", data.get("seed", 0), 0),
        params={k: dict(v) for k, v in params.items()},
        summary_json=out,
        interference=inter,
    )


def load_study(path: str | Path) -> Study:
    path = Path(path)
    data = read_toml(path, "study file", StudyError)
    return study_from_dict(data, path)


def merge_params(
    base: dict[str, dict[str, Any]], override: dict[str, dict[str, Any]]
) -> dict[str, dict[str, Any]]:
    """``override`` (e.g. from --param) on top of ``base`` (the study file's)."""
    out = {k: dict(v) for k, v in base.items()}
    for pid, values in override.items():
        out.setdefault(pid, {}).update(values)
    return out
