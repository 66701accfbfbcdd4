"""The report: figures and tables from a study recipe or from summary JSON files.

Recipe mode (one ``.toml``): ``crn_hil.app.recipe.run_recipe`` records, replays and
simulates what the recipe asks and writes the summaries to ``OUT/summaries/``; the figures
and tables are then made from those summaries exactly as in summary mode (JSON files
given directly). The detection figure is measured on the main study's scenario and the
scenario figure re-runs one H-ETP trial in-process.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from crn_hil.app.recipe import run_recipe
from crn_hil.dsp.detection_roc import measure_roc
from crn_hil.scenario import scenario_from_dict
from crn_hil.study.groups import ReportError, group_summaries
from crn_hil.study.report import DEFAULT_SETTLE, Extras, build_scene, relabelled, write_report
from crn_hil.study.report_recipe import DEFAULT_DETECTION_BLOCKS, load_recipe
from crn_hil.study.tables import format_table, study_headers, study_rows

if TYPE_CHECKING:
    from crn_hil.app.cluster_tasks import ClusterSpec


def load_summary_json(path: Path) -> dict[str, Any]:
    """A summary JSON document read from ``path`` (a ReportError saying what is wrong)."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ReportError(f"{path}: no such file") from None
    except OSError as exc:
        raise ReportError(f"cannot read {path}: {exc.strerror}") from None
    try:
        return json.loads(data.decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise ReportError(
            f"{path} is not JSON; give summary JSON files (from simulate/replay "
            "--summary-json) or one study recipe (.toml)"
        ) from None


@dataclass
class ReportRun:
    """What ``make_report`` did; ``lines()`` is what ``crn-hil report`` prints."""

    scenario_name: str
    runs: int
    frames: int
    table: str
    notes: list[str]
    written: list[Path]
    out: Path
    timings: dict[str, float] = field(default_factory=dict)

    def lines(self) -> list[str]:
        t = self.timings
        return [
            f"scenario {self.scenario_name}: {self.runs} runs, {self.frames} frames",
            self.table,
            *self.notes,
            f"figures + tables: {t['figures_s']:.1f} s; total {t['total_s']:.1f} s wall",
            f"wrote {len(self.written)} files to {self.out}: "
            + ", ".join(p.name for p in self.written),
        ]


def _inputs(
    paths: Sequence[Path], out: Path, settle_frame: int | None, detection_blocks: int | None,
    workers: int | None, quiet: bool, notes: list[str], cluster: ClusterSpec | None,
    batch: int | None = None,
) -> tuple[list[tuple[str, dict[str, Any]]], int, int]:  # fmt: skip
    """The summaries to report on, the settle frame and the detection blocks."""
    if not any(p.suffix == ".toml" for p in paths):
        if cluster is not None:
            raise ReportError(
                "--scheduler runs a study recipe's runs; summary JSON files need no runs: "
                "drop --scheduler, or give one recipe (.toml)"
            )
        docs = [(str(p), load_summary_json(p)) for p in paths]
        settle = settle_frame if settle_frame is not None else DEFAULT_SETTLE
        return docs, settle, detection_blocks or DEFAULT_DETECTION_BLOCKS
    if len(paths) != 1:
        raise ReportError("give one study recipe (.toml) or summary JSON files, not both")
    recipe = load_recipe(paths[0])
    settle = settle_frame if settle_frame is not None else recipe.settle_frame
    blocks = detection_blocks or recipe.detection_blocks
    # makes ``out`` once its inputs are checked
    ran = run_recipe(recipe, out, quiet, workers, cluster, batch)
    notes.append(
        f"recordings in {ran.recordings}: {ran.recorded} recorded now, "
        f"{ran.trials - ran.recorded} reused"
    )
    notes += [f"{k}: {v:.1f} s wall" for k, v in ran.timings.items()]
    return ran.docs, settle, blocks


def make_report(
    paths: Sequence[Path],
    out: Path,
    *,
    settle_frame: int | None = None,
    detection_blocks: int | None = None,
    workers: int | None = None,
    quiet: bool = False,
    batch: int | None = None,
    command: str | None = None,
    cluster: ClusterSpec | None = None,
) -> ReportRun:
    """Write the report of ``paths`` (one recipe, or summary JSON files) into ``out``.

    ``settle_frame`` and ``detection_blocks`` default to the recipe's (150 and 200 for
    summaries); ``command`` is quoted in ``report.md`` as what made it; ``cluster``: run
    the recipe's runs on that Dask scheduler (the same files, byte for byte)."""
    t_start = time.perf_counter()
    notes: list[str] = []
    docs, settle, blocks = _inputs(
        paths, out, settle_frame, detection_blocks, workers, quiet, notes, cluster, batch
    )
    inputs = group_summaries(docs)
    main = inputs.main
    t0 = time.perf_counter()
    scen = scenario_from_dict(main.scenario).with_frames(main.frames)
    roc = measure_roc(scen, int(main.runs[0]["seed"]), blocks=blocks)
    scene_run = next((r for r in main.runs if r["policy"] == "h-etp"), main.runs[0])
    scene = build_scene(main.scenario, scene_run)
    notes.append(f"detection + scenario figure data: {time.perf_counter() - t0:.1f} s wall")
    if inputs.no_ordering is None:
        notes.append("no no-ordering summary given: no_ordering_ecdf.png not made")
    t1 = time.perf_counter()
    written = write_report(out, inputs, Extras(roc=roc, scene=scene), settle, command, notes)
    figures_s = time.perf_counter() - t1
    s = min(settle, max(main.frames - 1, 0))
    table = format_table(study_headers(s), study_rows(relabelled(main), s))
    timings = {"figures_s": figures_s, "total_s": time.perf_counter() - t_start}
    name = main.scenario.get("name")
    return ReportRun(name, len(main.runs), main.frames, table, notes, written, out, timings)
