"""Paired comparison of a study's policies over trials, with 95 % bootstrap intervals.

    crn-hil simulate --study replays/paper.toml --summary-json paper30.json
    python benchmarks/paired_study.py paper30.json [--settle 150]
    python benchmarks/paired_study.py a.json b.json ... --pair h-etp:c-etp --pair random:oracle
    python benchmarks/paired_study.py paper30.json --exclude-seed 26   # a sensitivity check

Reads summary JSON files (``crn-hil simulate`` / ``replay`` / ``report``), labels each run by
its policy and, where its parameters differ from the first run of that policy, by them
(``h-etp (F=5)``, as the report does), keeps the seeds every label has (paired), and prints:

1. per label: the mean over trials of each trial's mean CC position error over frames
   >= ``--settle``, with its 95 % bootstrap interval; the geometric mean of the per-trial
   error ratio to the oracle on the same seed, with its interval; the regret fraction
   (sum of regret / sum of optimal utility; mean with interval, median); the median
   regret fraction after the commit; F_a(K); the NEES above chi2(0.99, 4 dof), as the
   median over trials of the per-trial fraction and pooled over every frame; frames with
   ``track_lost`` (total, and how many trials have any); the fraction of node-frames
   searching after a loss; the commit frame and both convergence frames (median over the
   trials that have one, and how many do);
2. per label with ``track_lost`` frames: how many are the CC's (position error beyond the
   gate's half-width, ``--gate-half-m``) and how many only a node's own loss (searching),
   and the trials that have any, as seed:frames;
3. per ``--pair A:B``: the geometric mean of the per-trial error ratio A / B (frames >=
   settle) and the mean paired difference of the regret fraction A - B, each with its
   interval, and which way the interval separates (or ``overlaps 1`` / ``overlaps 0``).

The intervals are ``crn_hil.study.stats.bootstrap_value`` (whole trials resampled).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from crn_hil.study.groups import Group
from crn_hil.study.stats import bootstrap_value
from crn_hil.study.tables import regret_fraction

DEFAULT_PAIRS = [
    "c-etp:oracle", "h-etp:c-etp", "c-etc:h-etp", "etp:h-etp", "c-etc:etp", "c-etp:c-etc",
    "random:oracle", "random:c-etp", "random:h-etp", "random:c-etc", "random:etp", "mc:random",
    "mc:oracle",
]  # fmt: skip


def _late_mean(run: dict[str, Any], settle: int) -> float:
    a = np.array([np.nan if v is None else v for v in run["position_error_m"][settle:]], float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else float("nan")


def _median_n(values: list[Any]) -> str:
    have = [v for v in values if v is not None]
    med = f"{np.median(have):g}" if have else "-"
    return f"{med} ({len(have)})"


def _ci(values: list[float], geometric: bool = False, fmt: str = ".3f") -> str:
    c, lo, hi = bootstrap_value(values, geometric=geometric)
    return f"{c:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]"


def load_labels(
    paths: list[Path], exclude: frozenset[int] = frozenset()
) -> dict[str, dict[int, dict[str, Any]]]:
    """label -> seed -> run, over the seeds every label has, less ``exclude``."""
    groups: dict[str, Group] = {}
    labels: dict[str, dict[int, dict[str, Any]]] = {}
    for path in paths:
        doc = json.loads(path.read_text())
        for r in doc["runs"]:
            g = groups.setdefault("main", Group(doc["scenario"]))
            labels.setdefault(g.label(r), {})[int(r["seed"])] = r
    common = set.intersection(*(set(v) for v in labels.values())) - exclude
    return {lab: {s: runs[s] for s in sorted(common)} for lab, runs in labels.items()}


def _nees(runs: list[dict[str, Any]]) -> tuple[float, float]:
    per_trial = [r["nees_above_chi2_99"] for r in runs if r.get("nees_above_chi2_99") is not None]
    pooled = [v for r in runs for v in r["nees"] if v is not None]
    above = np.mean(np.array(pooled) > 13.2767) if pooled else float("nan")
    return float(np.median(per_trial)) if per_trial else float("nan"), float(above)


def policy_table(labels: dict[str, dict[int, dict[str, Any]]], settle: int) -> None:
    oracle = labels.get("oracle")
    print(
        f"{'label':>16} {'n':>3} {'err m (k>=settle), mean [95% CI]':>34} "
        f"{'err/oracle gmean [95% CI]':>26} {'regret frac mean [CI]':>26} {'med':>6} "
        f"{'after_commit':>12} {'F_a(K)':>7} {'NEES>chi2 med/pool':>18} {'lost frames':>11} "
        f"{'search':>6} {'commit':>9} {'conv 5%':>9} {'conv 1dB':>9}"
    )
    for label, by_seed in labels.items():
        runs = list(by_seed.values())
        err = [_late_mean(r, settle) for r in runs]
        ratio = "-"
        if oracle is not None and label != "oracle":
            base = [_late_mean(oracle[s], settle) for s in by_seed]
            ratio = _ci([e / b for e, b in zip(err, base, strict=True)], True)
        frac = [regret_fraction(r) for r in runs]
        after = [r.get("regret_fraction_after_commit") for r in runs]
        after = [a for a in after if a is not None]
        nees_med, nees_pool = _nees(runs)
        lost = [r.get("track_lost_frames") or 0 for r in runs]
        search = np.mean([v for r in runs for row in r.get("nodes_lost", []) for v in row] or [0])
        print(
            f"{label:>16} {len(runs):3d} {_ci(err):>34} {ratio:>26} {_ci(frac, fmt='.4f'):>26} "
            f"{np.median(frac):6.4f} {(np.median(after) if after else np.nan):12.4f} "
            f"{np.mean([r['feedback_avg'][-1] for r in runs]):7.3f} "
            f"{nees_med:8.4f}/{nees_pool:.4f} {sum(lost):6d} ({sum(x > 0 for x in lost):2d}) "
            f"{search:6.4f} {_median_n([r.get('commit_frame') for r in runs]):>9} "
            f"{_median_n([r.get('convergence_frame') for r in runs]):>9} "
            f"{_median_n([r.get('convergence_frame_1db') for r in runs]):>9}"
        )


def loss_table(labels: dict[str, dict[int, dict[str, Any]]], gate_half_m: float) -> None:
    print(f"\n{'label':>16} {'lost frames':>11} {'CC beyond gate':>14} {'node only':>9}  "
          "trials with a loss (seed:lost frames/CC beyond gate)")  # fmt: skip
    for label, by_seed in labels.items():
        total = cc = node = 0
        where = []
        for seed, r in by_seed.items():
            lost = np.array([bool(x) for x in r.get("track_lost") or []])
            if not lost.any():
                continue
            err = np.array([np.inf if v is None else v for v in r["position_error_m"]])
            beyond = lost & (err > gate_half_m)
            total, cc, node = total + lost.sum(), cc + beyond.sum(), node + (lost & ~beyond).sum()
            where.append(f"{seed}:{lost.sum()}/{beyond.sum()}")
        if total:
            print(f"{label:>16} {total:11d} {cc:14d} {node:9d}  {' '.join(where)}")


def _verdict(c_lo_hi: tuple[float, float, float], neutral: float) -> str:
    _, lo, hi = c_lo_hi
    if hi < neutral:
        return "A lower"
    if lo > neutral:
        return "A higher"
    return f"overlaps {neutral:g}"


def pair_table(labels: dict[str, dict[int, dict[str, Any]]], pairs: list[str], settle: int):
    print(f"\n{'A:B':>22} {'err A/B gmean [95% CI]':>26} {'':>10} "
          f"{'regret frac A-B mean [95% CI]':>32} {'':>10}")  # fmt: skip
    for pair in pairs:
        a, b = pair.split(":")
        if a not in labels or b not in labels:
            continue
        seeds = list(labels[a])
        ratio = [_late_mean(labels[a][s], settle) / _late_mean(labels[b][s], settle) for s in seeds]
        diff = [regret_fraction(labels[a][s]) - regret_fraction(labels[b][s]) for s in seeds]
        r_ci = bootstrap_value(ratio, geometric=True)
        d_ci = bootstrap_value(diff)
        print(
            f"{pair:>22} {_ci(ratio, True):>26} {_verdict(r_ci, 1.0):>10} "
            f"{_ci(diff, fmt='+.4f'):>32} {_verdict(d_ci, 0.0):>10}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("summaries", type=Path, nargs="+")
    ap.add_argument("--settle", type=int, default=150)
    ap.add_argument("--exclude-seed", type=int, action="append", default=[],
                    help="leave this seed out of every label (repeatable)")  # fmt: skip
    ap.add_argument("--gate-half-m", type=float, default=165.0, help="the track_lost radius")
    ap.add_argument("--pair", action="append", help="A:B (repeatable; default: the paper's)")
    args = ap.parse_args()
    labels = load_labels(args.summaries, frozenset(args.exclude_seed))
    n = len(next(iter(labels.values())))
    left_out = f", seeds {args.exclude_seed} left out" if args.exclude_seed else ""
    print(f"{', '.join(map(str, args.summaries))}: {n} paired trials{left_out}, "
          f"frames >= {args.settle}")  # fmt: skip
    policy_table(labels, args.settle)
    loss_table(labels, args.gate_half_m)
    pair_table(labels, args.pair or DEFAULT_PAIRS, args.settle)


if __name__ == "__main__":
    main()
