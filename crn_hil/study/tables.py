"""Plain-text summary tables (pure; the CLI prints them)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def format_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    def cell(v: Any) -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            if v != 0 and (abs(v) >= 1e5 or abs(v) < 1e-3):
                return f"{v:.3g}"
            return f"{v:.3f}" if abs(v) < 100 else f"{v:.1f}"
        return str(v)

    text = [[cell(v) for v in r] for r in rows]
    widths = [
        max(len(h), *(len(r[i]) for r in text)) if text else len(h) for i, h in enumerate(headers)
    ]
    line = "  ".join(h.rjust(w) for h, w in zip(headers, widths, strict=True))
    out = [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in text]
    return "\n".join(out)


def policy_rows(runs: Sequence[dict[str, Any]], settle_frame: int = 100) -> list[list[Any]]:
    """One row per policy: means over trials of the run entries of a summary."""
    rows = []
    for policy in dict.fromkeys(r["policy"] for r in runs):
        rs = [r for r in runs if r["policy"] == policy]
        cum = [r["cumulative_regret"][-1] for r in rs]
        fa = [r["feedback_avg"][-1] for r in rs]
        errs = np.concatenate([np.asarray(r["position_error_m"], dtype=float) for r in rs])
        late = np.concatenate(
            [np.asarray(r["position_error_m"][settle_frame:], dtype=float) for r in rs]
        )
        det = [x is not None for r in rs for row in r["sinr_est_db"] for x in row]
        rows.append(
            [
                policy,
                len(rs),
                float(np.mean(cum)),
                float(np.mean(fa)),
                float(np.mean(errs)),
                float(np.mean(late)) if late.size else None,
                float(np.median(late)) if late.size else None,
                int(sum(sum(r["collisions"]) for r in rs)),
                float(np.mean(det)),
            ]
        )
    return rows


POLICY_HEADERS = [
    "policy",
    "trials",
    "cum_regret",
    "F_a(K)",
    "err_mean_m",
    "err_mean_m(k>=100)",
    "err_med_m(k>=100)",
    "collisions",
    "P_detect",
]


def _pct(values: np.ndarray, q: float) -> float | None:
    return float(np.percentile(values, q)) if values.size else None


def regret_fraction(run: dict[str, Any]) -> float:
    """Share of the optimal utility a run lost: sum(regret) / sum(optimal utility).

    Scale-free: linear SINR spans decades (a target passing close to a node dominates
    the raw regret of a whole study), so this is the comparable number across trials.
    The chosen utility is the sum of the true per-node SINR of the chosen channels.
    """
    chosen = float(np.sum(10 ** (np.asarray(run["sinr_true_db"], dtype=float) / 10)))
    lost = float(np.sum(run["regret"]))
    return lost / (chosen + lost) if chosen + lost > 0 else 0.0


def _present(runs: Sequence[dict[str, Any]], key: str) -> list[int]:
    """The runs' values of ``key`` that are not null (a summary without the key has none)."""
    return [r[key] for r in runs if r.get(key) is not None]


def study_rows(runs: Sequence[dict[str, Any]], settle_frame: int = 150) -> list[list[Any]]:
    """One row per policy for a study: regret, F_a, error percentiles, convergence.

    Regret: mean over trials and frames of the per-frame regret, the mean and the median
    over trials of the final cumulative regret, and the median over trials of the regret
    fraction (:func:`regret_fraction`). Errors: percentiles over every frame of every trial,
    whole run and from ``settle_frame`` on. Commit and convergence (the three measures of
    "converged"): the median ``commit_frame`` over the trials that committed, and the
    median ``convergence_frame`` (within 5 % of the optimal utility) and
    ``convergence_frame_1db`` over the trials that have one, each with how many do.
    """
    rows = []
    for policy in dict.fromkeys(r["policy"] for r in runs):
        rs = [r for r in runs if r["policy"] == policy]
        regret = np.concatenate([np.asarray(r["regret"], dtype=float) for r in rs])
        errs = np.concatenate([np.asarray(r["position_error_m"], dtype=float) for r in rs])
        late = np.concatenate(
            [np.asarray(r["position_error_m"][settle_frame:], dtype=float) for r in rs]
        )
        commit = _present(rs, "commit_frame")
        done = _present(rs, "convergence_frame")
        done_1db = _present(rs, "convergence_frame_1db")
        final = [r["cumulative_regret"][-1] for r in rs]
        rows.append(
            [
                policy,
                len(rs),
                float(np.mean(regret)),
                float(np.mean(final)),
                float(np.median(final)),
                float(np.median([regret_fraction(r) for r in rs])),
                float(np.mean([r["feedback_avg"][-1] for r in rs])),
                _pct(errs, 50),
                _pct(errs, 90),
                _pct(late, 50),
                _pct(late, 90),
                float(np.mean([sum(r["collisions"]) for r in rs])),
                float(np.median(commit)) if commit else None,
                f"{len(commit)}/{len(rs)}",
                float(np.median(done)) if done else None,
                f"{len(done)}/{len(rs)}",
                float(np.median(done_1db)) if done_1db else None,
                f"{len(done_1db)}/{len(rs)}",
            ]
        )
    return rows


def study_headers(settle_frame: int = 150) -> list[str]:
    return [
        "policy",
        "trials",
        "regret/frame",
        "cum_regret(K)",
        "cum_regret_med(K)",
        "regret_frac_med",
        "F_a(K)",
        "err_p50_m",
        "err_p90_m",
        f"err_p50_m(k>={settle_frame})",
        f"err_p90_m(k>={settle_frame})",
        "collisions",
        "commit_frame_med",
        "committed",
        "conv_frame_med",
        "converged",
        "conv_1db_med",
        "converged_1db",
    ]
