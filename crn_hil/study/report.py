"""The report: figures, markdown and CSV tables from summary-JSON documents (pure).

The summaries arrive sorted into the main study, the long run and no-ordering
(``crn_hil.study.groups``). Each figure's caption in the index (``FIGURES`` and the trial
counts) says what its lines and bands are; the statistics are in ``crn_hil.study.stats``.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from crn_hil.files import write_atomic
from crn_hil.study import plots
from crn_hil.study.captions import FIGURES, figure_counts
from crn_hil.study.groups import (
    LONG_RUN_FRAMES,
    SHORT_KEYS,
    Group,
    Inputs,
)
from crn_hil.study.stats import bootstrap_value
from crn_hil.study.tables import study_headers, study_rows

DEFAULT_SETTLE = 150


# -- tables --------------------------------------------------------------------------------
def relabelled(group: Group) -> list[dict[str, Any]]:
    return [dict(r, policy=group.label(r)) for r in group.runs]


def tradeoff_points(group: Group, settle: int) -> list[dict[str, Any]]:
    """Per label: mean F_a(K), mean position error (of per-trial means) and, if an oracle
    ran, the geometric mean of the per-trial error ratios to it, each with its 95 %
    bootstrap interval (``<key>_lo``, ``<key>_hi``; see ``stats.bootstrap_band``).

    Paired comparison: only the trials (seeds) that every label has are used, so a variant
    run on the first n recordings is compared with the other policies on the same n."""
    labels = group.by_label()
    common = set.intersection(*({int(r["seed"]) for r in rs} for rs in labels.values()))
    oracle = {int(r["seed"]): r for r in labels.get("oracle", [])}
    points = []
    for label, runs in labels.items():
        runs = [r for r in runs if int(r["seed"]) in common] or runs
        point: dict[str, Any] = {}
        values = {
            "fa": [r["feedback_avg"][-1] for r in runs],
            "err": [_nanmean(r["position_error_m"]) for r in runs],
            "err_late": [_nanmean(r["position_error_m"][settle:]) for r in runs],
        }
        for key, vals in values.items():
            point[key], point[f"{key}_lo"], point[f"{key}_hi"] = bootstrap_value(vals)
        for key, start in (("ratio", 0), ("ratio_late", settle)):
            point[key] = point[f"{key}_lo"] = point[f"{key}_hi"] = None
            if oracle and all(int(r["seed"]) in oracle for r in runs):
                o = [oracle[int(r["seed"])] for r in runs]
                ratios = [_nanmean(r["position_error_m"][start:])
                          / _nanmean(b["position_error_m"][start:])
                          for r, b in zip(runs, o, strict=True)]  # fmt: skip
                point[key], point[f"{key}_lo"], point[f"{key}_hi"] = bootstrap_value(
                    ratios, geometric=True
                )
        primary = group.primary.get(runs[0]["policy"], {})
        point.update(
            primary_text=", ".join(
                f"{SHORT_KEYS[k]}={v}" for k, v in primary.items() if k in SHORT_KEYS
            ),
            label=label,
            family=runs[0]["policy"],
            trials=len(runs),
            settle=settle,
        )
        points.append(point)
    return points


def _nanmean(values: Sequence[float | None]) -> float:
    a = np.array([np.nan if v is None else v for v in values], dtype=float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else float("nan")


TRADEOFF_HEADERS = [
    "policy",
    "trials",
    "F_a(K)",
    "F_a(K)_lo95",
    "F_a(K)_hi95",
    "err_mean_m",
    "err_mean_m_lo95",
    "err_mean_m_hi95",
    "err_mean_m(k>=settle)",
    "err_mean_m(k>=settle)_lo95",
    "err_mean_m(k>=settle)_hi95",
    "err/oracle_gmean(k>=settle)",
    "err/oracle_gmean(k>=settle)_lo95",
    "err/oracle_gmean(k>=settle)_hi95",
]


def tradeoff_rows(points: Sequence[Mapping[str, Any]]) -> list[list[Any]]:
    keys = ["label", "trials"] + [
        f"{k}{end}" for k in ("fa", "err", "err_late", "ratio_late") for end in ("", "_lo", "_hi")
    ]
    return [[p[k] for k in keys] for p in points]


def _md_cell(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(_md_cell(v) for v in r) + " |" for r in rows]
    return "\n".join(lines)


def csv_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(headers)
    for r in rows:
        w.writerow(["" if v is None else (f"{v:.9g}" if isinstance(v, float) else v) for v in r])
    return buf.getvalue()


# -- the whole report ----------------------------------------------------------------------
@dataclass
class Extras:
    """What the figures need beyond the summaries (built by the caller, see ``report``)."""

    roc: dict[str, Any] | None = None
    scene: dict[str, Any] | None = None


Figures = list[tuple[str, Callable[[Path], Path]]]  # file name, what draws it there


def _study_figures(main: Group, settle: int) -> Figures:
    """The per-frame figures of the main study (paper Figs. 4 to 8)."""
    primary = main.by_label(primary_only=True)
    sub = f"scenario {main.scenario.get('name', '?')}, {main.frames} frames"
    return [
        ("regret.png", lambda p: plots.regret_figure(primary, p, f"Regret ({sub})")),
        (
            "feedback.png",
            lambda p: plots.curve_figure(
                primary, "feedback_avg", p, f"Average feedback F_a(k) ({sub})",
                "F_a(k) (values per node per frame)",
            ),
        ),
        (
            "error.png",
            lambda p: plots.curve_figure(
                primary, "position_error_m", p, f"CC position error ({sub})",
                "CC position error (m)", logy=True, smooth=plots.ERROR_SMOOTH,
            ),
        ),
        ("ecdf.png", lambda p: plots.ecdf_figure(primary, p, f"Error ECDF ({sub})")),
        (
            "ecdf_converged.png",
            lambda p: plots.ecdf_figure(
                primary, p, f"Error ECDF after convergence ({sub})", start=settle
            ),
        ),
    ]  # fmt: skip


def _other_figures(
    inputs: Inputs, extras: Extras, settle: int, points: Sequence[Mapping[str, Any]]
) -> Figures:
    """The long run, no-ordering, trade-off, detection and scenario figures."""
    main = inputs.main
    name = main.scenario.get("name", "?")
    sub = f"scenario {name}, {main.frames} frames"
    long_group = inputs.long_run or main
    long_frames = long_group.frames
    long_note = "" if long_frames >= LONG_RUN_FRAMES else f" - only {long_frames} frames given"
    todo: Figures = [
        (
            "long_run_regret.png",
            lambda p: plots.regret_figure(
                long_group.by_label(primary_only=True), p,
                f"Long run ({long_group.scenario.get('name')}, {long_frames} frames{long_note})",
            ),
        )
    ]  # fmt: skip
    if inputs.no_ordering is not None:
        nog = inputs.no_ordering
        todo.append(
            (
                "no_ordering_ecdf.png",
                lambda p: plots.ecdf_figure(
                    nog.by_label(primary_only=True), p,
                    f"Error ECDF without the ordering assumption ({nog.scenario.get('name')}, "
                    f"{nog.frames} frames, k >= {settle})",
                    start=settle,
                ),
            )
        )  # fmt: skip
    todo.append(
        (
            "tradeoff.png",
            lambda p: plots.tradeoff_figure(
                points, p, f"Feedback against performance ({sub}, {points[0]['trials']} trials)"
            ),
        )
    )
    if extras.roc is not None:
        roc = extras.roc
        todo.append(("detection.png", lambda p: plots.roc_figure(roc, p, f"Detection ({name})")))
    if extras.scene is not None:
        scene = extras.scene
        todo.append(("scenario.png", lambda p: plots.scenario_figure(scene, p, f"Scenario {name}")))
    return todo


def _tables(
    inputs: Inputs, settle: int, points: Sequence[Mapping[str, Any]]
) -> tuple[str, str, str]:
    """(table.md text, table.csv text, tradeoff.csv text)."""
    main = inputs.main
    tables = [("study", main)]
    if inputs.long_run is not None:
        tables.append(("long run", inputs.long_run))
    if inputs.no_ordering is not None:
        tables.append(("no ordering", inputs.no_ordering))
    md = []
    csv_rows: list[list[Any]] = []
    head = ["study"] + study_headers(settle)
    for title, g in tables:
        s = min(settle, max(g.frames - 1, 0))
        rows = study_rows(relabelled(g), s)
        md.append(
            f"### {title}: scenario {g.scenario.get('name')}, {g.frames} frames, "
            f"seeds {_seed_text(g.seeds)}\n\n" + markdown_table(study_headers(s), rows)
        )
        csv_rows += [[title] + r for r in rows]
    md.append(
        f"### feedback-performance trade-off (scenario {main.scenario.get('name', '?')}, "
        f"settle frame {settle}, the {points[0]['trials']} trials every label has)\n\n"
        + markdown_table(TRADEOFF_HEADERS, tradeoff_rows(points))
    )
    tradeoff = csv_table(TRADEOFF_HEADERS, tradeoff_rows(points))
    return "\n\n".join(md), csv_table(head, csv_rows), tradeoff


def write_report(
    out_dir: str | Path,
    inputs: Inputs,
    extras: Extras,
    settle: int = DEFAULT_SETTLE,
    command: str | None = None,
    notes: Sequence[str] = (),
) -> list[Path]:
    """Write every figure and table into ``out_dir``; returns the files written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    settle = min(settle, max(inputs.main.frames - 1, 0))
    points = tradeoff_points(inputs.main, settle)
    figures = _study_figures(inputs.main, settle) + _other_figures(inputs, extras, settle, points)
    written = [make(out / fname) for fname, make in figures]
    md, table_csv, tradeoff_csv = _tables(inputs, settle, points)
    for fname, text in (
        ("table.md", md + "\n"), ("table.csv", table_csv), ("tradeoff.csv", tradeoff_csv)
    ):  # fmt: skip
        write_atomic(out / fname, text)
        written.append(out / fname)
    index = out / "report.md"
    counts = figure_counts(inputs, points, settle)
    write_atomic(index, _index(written, command, notes, md, extras, counts))
    written.append(index)
    return written


def _seed_text(seeds: Sequence[int]) -> str:
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}..{seeds[-1]}"
    return ", ".join(map(str, seeds))


def _index(files, command, notes, tables, extras: Extras, counts=None) -> str:
    lines = ["# crn-hil report", ""]
    if command:
        lines += ["Made by:", "", "```", command, "```", ""]
    lines += ["## Figures", ""]
    for f in files:
        if f.suffix == ".png":
            over = (counts or {}).get(f.name)
            lines.append(
                f"* `{f.name}`: {FIGURES.get(f.name, '')}" + (f" ({over})" if over else "")
            )
    lines += ["", f"Bootstrap intervals: {plots.BOOTSTRAP}.", ""]
    if extras.roc is not None:
        lines += ["## Detection (measured)", ""]
        rows = [
            [c["case"], c["node"], c["channel"], c["sinr_db"], c["post_sinr_db"], c["design_pd"],
             c["design_pfa_cell"], c["processor_agrees"]]
            for c in extras.roc["cases"]
        ]  # fmt: skip
        lines.append(
            markdown_table(
                ["case", "node", "channel", "SINR_dB", "post_SINR_dB", "P_d(design)",
                 "P_fa/cell(design)", "stat==process()"],
                rows,
            )
        )  # fmt: skip
        lines.append("")
    if notes:
        lines += ["## Notes", ""] + [f"* {n}" for n in notes] + [""]
    lines += ["## Tables", "", tables, ""]
    return "\n".join(lines)


def build_scene(scenario_dict: Mapping[str, Any], run: Mapping[str, Any]) -> dict[str, Any]:
    """Nodes, true target path and CC track of ``run``, re-run in-process (deterministic:
    the same seed and parameters give the same track as the run summarised)."""
    from crn_hil.rf.geometry import frame_mid_s, make_geometry
    from crn_hil.run.engine import run_trial
    from crn_hil.scenario import scenario_from_dict

    scenario = scenario_from_dict(dict(scenario_dict)).with_frames(len(run["regret"]))
    seed = int(run["seed"])
    geo = make_geometry(scenario, seed)
    track: list[tuple[float, float]] = []

    class _Track:
        def on_frame(self, rec) -> None:
            track.append(tuple(rec.state.position_m))

    run_trial(scenario, run["policy"], seed, params=dict(run["params"]), observer=_Track())
    t = [frame_mid_s(scenario, k) for k in range(scenario.run.frames)]
    return {
        "nodes_m": geo.nodes_m.tolist(),
        "target_m": geo.target_at(np.array(t)).tolist(),
        "track_m": track,
        "area_m": scenario.network.area_m,
        "policy": run["policy"],
        "seed": seed,
    }
