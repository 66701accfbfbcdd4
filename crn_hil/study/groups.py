"""Summaries sorted into the parts of a report (pure).

Summaries are grouped by what they hold:

* the *main* study: the summaries on one scenario with the reward-ordering assumption on and
  fewer than ``LONG_RUN_FRAMES`` frames. Per policy, the parameters seen first are the
  policy's *primary* variant (plotted in the per-frame figures); other parameter sets of
  the same policy (e.g. H-ETP at other feedback periods) are *variants*, labelled by the
  parameters that differ, and appear in the tables and the feedback-performance trade-off;
* the *long run*: runs of at least ``LONG_RUN_FRAMES`` frames (Musical Chairs' convergence);
* *no ordering*: runs on a scenario with ``interference.ordering = false`` (paper Fig. 9).

A summary written by ``crn-hil report`` from a recipe says which part it is
(``study.part``: study, tradeoff, long_run, no_ordering); that takes precedence.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from crn_hil.errors import CrnHilError
from crn_hil.run.summary import SUMMARY_FORMAT

LONG_RUN_FRAMES = 3000
SHORT_KEYS = {"feedback_period": "F"}


class ReportError(CrnHilError):
    """Report inputs are invalid (not a summary, mixed scenarios, nothing to plot)."""


def check_summary(doc: Any, where: str) -> dict[str, Any]:
    """``doc`` if it is a crn-hil summary JSON document, else a ReportError."""
    if not isinstance(doc, dict) or doc.get("format") != SUMMARY_FORMAT:
        raise ReportError(
            f'{where} is not a crn-hil summary JSON (expected "format": "{SUMMARY_FORMAT}"; '
            "write one with `crn-hil simulate --summary-json` or `crn-hil replay --summary-json`)"
        )
    runs = doc.get("runs")
    if not isinstance(runs, list) or not runs or "scenario" not in doc:
        raise ReportError(f"{where}: a summary with no runs or no scenario; nothing to report")
    need = ("policy", "params", "regret", "cumulative_regret", "feedback_avg", "position_error_m")
    for i, r in enumerate(runs):
        missing = [k for k in need if not isinstance(r, dict) or k not in r]
        if missing:
            raise ReportError(f"{where}: run {i} lacks {', '.join(missing)}")
    return doc


def _param_text(params: Mapping[str, Any], base: Mapping[str, Any]) -> str:
    diff = [k for k in params if params.get(k) != base.get(k)]
    return ", ".join(f"{SHORT_KEYS.get(k, k)}={params[k]}" for k in diff)


@dataclass
class Group:
    """Runs of one scenario with a label per run (policy, or policy + differing params)."""

    scenario: dict[str, Any]
    runs: list[dict[str, Any]] = field(default_factory=list)
    primary: dict[str, dict[str, Any]] = field(default_factory=dict)  # policy -> params

    def label(self, run: Mapping[str, Any]) -> str:
        base = self.primary.setdefault(run["policy"], dict(run["params"]))
        text = _param_text(run["params"], base)
        return f"{run['policy']} ({text})" if text else run["policy"]

    def by_label(self, primary_only: bool = False) -> dict[str, list[dict[str, Any]]]:
        out: dict[str, list[dict[str, Any]]] = {}
        for r in self.runs:
            lab = self.label(r)
            if primary_only and lab != r["policy"]:
                continue
            out.setdefault(lab, []).append(r)
        return out

    @property
    def frames(self) -> int:
        return min(len(r["regret"]) for r in self.runs)

    @property
    def seeds(self) -> list[int]:
        return sorted({int(r["seed"]) for r in self.runs})


def _scenario_key(s: Mapping[str, Any]) -> str:
    s = dict(s)
    s["run"] = {}  # frames may differ (prefixes, long runs)
    return repr(sorted((k, repr(v)) for k, v in s.items()))


@dataclass
class Inputs:
    main: Group
    long_run: Group | None = None
    no_ordering: Group | None = None
    studies: list[dict[str, Any]] = field(default_factory=list)


def group_summaries(docs: Sequence[tuple[str, dict[str, Any]]]) -> Inputs:
    """Sort (name, summary) pairs into the main study, the long run and no-ordering."""
    main: Group | None = None
    long_run: Group | None = None
    no_ord: Group | None = None
    studies = []
    for where, doc in docs:
        check_summary(doc, where)
        if "study" in doc:
            studies.append(doc["study"])
        scen = doc["scenario"]
        ordering = scen.get("interference", {}).get("ordering", True)
        part = doc.get("study", {}).get("part") if isinstance(doc.get("study"), dict) else None
        for r in doc["runs"]:
            long = len(r["regret"]) >= LONG_RUN_FRAMES if part is None else part == "long_run"
            if not ordering or part == "no_ordering":
                if no_ord is None:
                    no_ord = Group(scen)
                target = no_ord
            elif long:
                if long_run is None:
                    long_run = Group(scen)
                target = long_run
            else:
                if main is None:
                    main = Group(scen)
                target = main
            if _scenario_key(target.scenario) != _scenario_key(scen):
                raise ReportError(
                    f"{where}: its scenario ({scen.get('name')!r}) differs from the one of the "
                    f"other summaries ({target.scenario.get('name')!r}); report one study at a "
                    "time (no-ordering and long-run summaries may be added)"
                )
            target.runs.append(r)
    if main is None:
        if long_run is not None:  # only long runs: they are the main study too
            main = Group(long_run.scenario, list(long_run.runs))
        else:
            raise ReportError(
                "no summary on a scenario with the ordering assumption: the main study is "
                "missing (give its summary JSON or a study recipe)"
            )
    for g in (main, long_run, no_ord):
        if g is not None:
            g.by_label()  # fix the primary variants in file order
    return Inputs(main, long_run, no_ord, studies)
