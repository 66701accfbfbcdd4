"""Captions of the report's figures: what each figure's lines and bands are, over what.

``FIGURES`` holds the fixed part of each caption (the line and band texts come from
``crn_hil.study.plots``, which draws them, so caption and figure agree); ``figure_counts``
adds how many trials and which frames each figure's curves are over.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from crn_hil.study import plots
from crn_hil.study.stats import CONFIDENCE

if TYPE_CHECKING:
    from crn_hil.study.groups import Inputs

_REGRET = (
    f"left: cumulative regret R(k), middle: R(k) / k (both log y; zero, the oracle's, not drawn), "
    f"{plots.MEDIAN_IQR}; right: per-frame regret / optimal utility (10-frame trailing "
    f"mean), {plots.MEAN_CI}"
)
_ECDF = (
    f"{plots.ECDF_CI}; the x axis spans the {plots.ECDF_SHOWN[0]:g} % to "
    f"{plots.ECDF_SHOWN[1]:g} % quantiles of all errors in the figure"
)
FIGURES = {
    "regret.png": f"regret vs frame (paper Fig. 4). {_REGRET}",
    "feedback.png": f"average feedback F_a(k) vs frame (paper Fig. 5). {plots.MEAN_CI}",
    "error.png": (
        "CC position error vs frame, log y (paper Fig. 6); each trial's error is first "
        f"averaged over a trailing {plots.ERROR_SMOOTH}-frame window. {plots.GEO_CI}"
    ),
    "ecdf.png": f"ECDF of the position error, every frame (paper Fig. 7). {_ECDF}",
    "ecdf_converged.png": f"ECDF of the position error after convergence (paper Fig. 8). {_ECDF}",
    "long_run_regret.png": (
        f"regret over a long run, Musical Chairs included (paper Fig. 9). {_REGRET}"
    ),
    "no_ordering_ecdf.png": (
        "ECDF of the error after convergence without the ordering assumption (paper Fig. 10). "
        f"{_ECDF}"
    ),
    "tradeoff.png": (
        "feedback-performance trade-off, whole run and after convergence. x: mean F_a(K) "
        "over trials; y: geometric mean over trials of each trial's mean error / the oracle's "
        "on the same trial (without an oracle: mean over trials of each trial's mean error); "
        f"bars: {CONFIDENCE:.0%} bootstrap intervals; a policy's parameter variants are joined"
    ),
    "detection.png": "measured P_d against P_fa at the worst/typical/best pair (paper Fig. 2)",
    "scenario.png": "nodes, target path and CC track of one trial (paper Fig. 3)",
}


def _trials_text(groups: Mapping[str, Sequence[Any]]) -> str:
    """The trial count of every curve, or each label's count where they differ."""
    n = {label: len(runs) for label, runs in groups.items()}
    if len(set(n.values())) == 1:
        count = next(iter(n.values()))
        return f"{count} trial{'s' if count != 1 else ''} per curve"
    return "trials per curve: " + ", ".join(f"{k} {v}" for k, v in n.items())


def figure_counts(inputs: Inputs, points: Sequence[Mapping[str, Any]], settle: int) -> dict:
    """Figure name -> what its curves are over (trials, frames), for the captions."""
    main = inputs.main.by_label(primary_only=True)
    frames = f"{inputs.main.frames} frames"
    out = {name: f"{_trials_text(main)}, {frames}" for name in
           ("regret.png", "feedback.png", "error.png", "ecdf.png")}  # fmt: skip
    out["ecdf_converged.png"] = f"{_trials_text(main)}, frames k >= {settle}"
    long_group = inputs.long_run or inputs.main
    out["long_run_regret.png"] = (
        f"{_trials_text(long_group.by_label(primary_only=True))}, {long_group.frames} frames"
    )
    if inputs.no_ordering is not None:
        nog = inputs.no_ordering
        out["no_ordering_ecdf.png"] = (
            f"{_trials_text(nog.by_label(primary_only=True))}, frames k >= {settle}"
        )
    if points:
        out["tradeoff.png"] = (
            f"{points[0]['trials']} trials per point, the trials every label has; "
            f"after convergence: frames k >= {settle}"
        )
    return out
