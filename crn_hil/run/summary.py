"""The summary JSON: the contract scripts and later tools read (keys in the README)."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from crn_hil import __version__
from crn_hil.files import check_outputs, write_atomic
from crn_hil.run.metrics import TrialResult
from crn_hil.scenario import Scenario

SUMMARY_FORMAT = "crn-hil-summary/1"


def _clean(x: Any) -> Any:
    """JSON-safe, deterministic: floats rounded to 9 significant digits, NaN -> null."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float):
        if not math.isfinite(x):
            return None
        return float(f"{x:.9g}")
    return x


def run_entry(result: TrialResult) -> dict[str, Any]:
    pf = result.per_frame
    m = len(pf["channels"][0]) if pf.get("channels") else 1
    feedback = np.cumsum(pf["feedback_values"]) / (m * np.arange(1, len(pf["feedback_values"]) + 1))
    entry = {
        "policy": result.policy,
        "trial": result.trial,
        "seed": result.seed,
        "params": result.params,
        "frames": len(pf["regret"]),
        "regret": pf["regret"],
        "cumulative_regret": np.cumsum(pf["regret"]).tolist(),
        "feedback_values": pf["feedback_values"],
        "feedback_avg": feedback.tolist(),
        "position_error_m": pf["position_error_m"],
        "collisions": pf["collisions"],
        "channels": pf["channels"],
        "optimal_channels": [list(o) for o in pf["optimal"]],
        "sinr_true_db": pf["sinr_true_db"],
        "sinr_est_db": pf["sinr_est_db"],
        "range_error_m": pf["range_error_m"],
        "detected": pf.get("detected"),
        "detecting_nodes": pf.get("detecting_nodes"),
        "nodes_lost": pf.get("nodes_lost"),
        "nees": pf.get("nees"),
        "track_lost": pf.get("track_lost"),
        "cc_reinitiated": pf.get("cc_reinitiated"),
    }
    entry.update(result.extras)
    return entry


def build_summary(scenario: Scenario, seed: int, results: list[TrialResult]) -> dict[str, Any]:
    return _clean(
        {
            "format": SUMMARY_FORMAT,
            "crn_hil_version": __version__,
            "scenario": scenario.to_dict(),
            "seed": seed,
            "runs": [run_entry(r) for r in results],
        }
    )


def check_summary_path(
    path: str | Path | None, *, force: bool = False, inputs: Iterable[str | Path | None] = ()
) -> None:
    """Fail before any work if the summary may not or could not be written to ``path``: an
    existing file without ``force``, an input, a directory, a missing or unwritable one."""
    check_outputs({"--summary-json": path}, inputs, force=force)


def write_summary(path: str | Path, summary: dict[str, Any]) -> None:
    """Write the summary to ``path`` whole (a temporary file renamed when complete)."""
    text = json.dumps(summary, sort_keys=True, separators=(",", ":"), allow_nan=False)
    write_atomic(path, text + "\n")
