"""Details behind a study's tables: commits, collisions, per-seed errors, node losses, CC losses.

    python benchmarks/study_details.py paper30.json [--settle 150] [--same h-etp:etp]
    python benchmarks/study_details.py loop3.json --tail 500 --after-frame 2600
    python benchmarks/study_details.py paper30.json --exclude-seed 26

Per label (policy, or policy with its differing parameters, as ``paired_study.py``):

* commit frames (min / quartiles / max), the regret fraction after the commit (quartiles
  and how many trials stay below 5 %), collisions per trial (min / median / max), each
  trial's mean CC error from ``--settle`` on (min / median / max, and ``--seed``'s);
* the nodes' own losses: losses after frame 0 and the frame each starts (the most common
  ones), how many of those nodes had detected the target at most once / never before, how
  many are not lost at the end; over the lost node-frames, the post-integration SINR the
  node would have had with its beam on the target (true per-sample SINR of its channel
  plus the scenario's processing gain: percentiles and the share at >= 16 dB), how many
  loss episodes there are and how many lost node-frames fall on even and on odd frames;
* per run whose CC error passes ``--gate-half-m``: the first such frame, the most nodes
  detecting in the 40 frames before it, and the error at the last frame;
* per run with ``--tail N``: the regret fraction over the last N frames, collisions after
  ``--after-frame``, the median error;
* with ``--same A:B``: per seed, the frames on which A and B chose the same channels.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path
from typing import Any

import numpy as np
from paired_study import load_labels

from crn_hil.rf.radar_equation import processing_gain
from crn_hil.scenario import scenario_from_dict


def _q(values, fmt=".4g") -> str:
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if not v.size:
        return "-"
    q = np.percentile(v, [0, 25, 50, 75, 100])
    return " / ".join(f"{x:{fmt}}" for x in q)


def _late(run: dict[str, Any], settle: int) -> float:
    return float(np.mean([np.inf if v is None else v for v in run["position_error_m"][settle:]]))


def summary_lines(label: str, runs: dict[int, dict[str, Any]], settle: int, seed: int | None):
    rs = list(runs.values())
    after = [r.get("regret_fraction_after_commit") for r in rs]
    have = [a for a in after if a is not None]
    err = [_late(r, settle) for r in rs]
    print(f"\n## {label} ({len(rs)} trials)")
    print(f"commit frame min/q1/median/q3/max: {_q([r.get('commit_frame') for r in rs])}")
    print(f"regret fraction after commit (same): {_q(after)}; below 5 %: "
          f"{sum(a < 0.05 for a in have)} of {len(have)}")  # fmt: skip
    print(f"collisions per trial: {_q([sum(r['collisions']) for r in rs], '.0f')}")
    print(f"mean error k>={settle} per trial (min/q1/median/q3/max): {_q(err)}")
    if seed is not None and seed in runs:
        print(f"seed {seed}: mean error k>={settle} {_late(runs[seed], settle):.4g} m")


def node_losses(runs: dict[int, dict[str, Any]], gain_db: float) -> None:
    firsts: collections.Counter = collections.Counter()
    before, recovered, post, episodes, even, odd = [], 0, [], 0, 0, 0
    for r in runs.values():
        lost = np.array(r.get("nodes_lost") or [], dtype=bool)
        if lost.size == 0:
            continue
        det = np.array(r["detected"], dtype=bool)
        sinr = np.array(r["sinr_true_db"], dtype=float) + gain_db
        post += sinr[lost].tolist()
        episodes += int(np.sum(lost[:-1] & ~lost[1:]) + np.sum(lost[-1]))
        even, odd = even + int(lost[0::2].sum()), odd + int(lost[1::2].sum())
        for m in range(lost.shape[1]):
            if not lost[:, m].any() or lost[0, m]:
                continue  # no loss, or a node that starts by searching (no loss)
            f = int(np.argmax(lost[:, m]))
            firsts[f] += 1
            before.append(int(det[:f, m].sum()))
            recovered += int(not lost[-1, m])
    n = sum(firsts.values())
    print(f"node losses after frame 0: {n}; first lost frame (most common): "
          f"{firsts.most_common(6)}; detected at most once before: "
          f"{sum(b <= 1 for b in before)}, never: {sum(b == 0 for b in before)}; "
          f"not lost at the end: {recovered}")  # fmt: skip
    if post:
        p = np.asarray(post)
        print(f"lost node-frames {p.size}: post SINR on target p10/p50/p90 "
              f"{np.percentile(p, [10, 50, 90]).round(1).tolist()} dB, >= 16 dB "
              f"{np.mean(p >= 16):.3f}; episodes {episodes}; on even / odd frames "
              f"{even} / {odd}")  # fmt: skip


def cc_losses(runs: dict[int, dict[str, Any]], gate_half_m: float) -> None:
    for seed, r in runs.items():
        e = np.array([np.inf if v is None else v for v in r["position_error_m"]])
        if not (e > gate_half_m).any():
            continue
        f = int(np.argmax(e > gate_half_m))
        dn = r["detecting_nodes"][max(f - 40, 0) : f + 1]
        print(f"seed {seed}: CC beyond {gate_half_m:g} m from frame {f} "
              f"({int((e > gate_half_m).sum())} frames), at most {max(dn)} nodes detecting "
              f"in the 40 frames before; error at the last frame {e[-1]:.0f} m")  # fmt: skip


def tail_lines(runs: dict[int, dict[str, Any]], tail: int, after_frame: int) -> None:
    for seed, r in runs.items():
        reg = np.asarray(r["regret"], dtype=float)
        chosen = np.sum(10 ** (np.asarray(r["sinr_true_db"], dtype=float) / 10), axis=1)
        frac = reg[-tail:].sum() / max((reg + chosen)[-tail:].sum(), 1e-300)
        print(f"seed {seed}: regret fraction over the last {tail} frames {frac:.3f}, "
              f"collisions after frame {after_frame}: {sum(r['collisions'][after_frame:])}, "
              f"median error {np.median(r['position_error_m']):.3g} m")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("summaries", type=Path, nargs="+")
    ap.add_argument("--settle", type=int, default=150)
    ap.add_argument("--seed", type=int, default=None, help="print this seed's error too")
    ap.add_argument("--gate-half-m", type=float, default=165.0)
    ap.add_argument("--tail", type=int, default=0)
    ap.add_argument("--after-frame", type=int, default=0)
    ap.add_argument("--same", action="append", default=[], help="A:B (repeatable)")
    ap.add_argument("--exclude-seed", type=int, action="append", default=[])
    args = ap.parse_args()
    labels = load_labels(args.summaries, frozenset(args.exclude_seed))
    scenario = scenario_from_dict(json.loads(args.summaries[0].read_text())["scenario"])
    gain_db = 10 * np.log10(processing_gain(scenario))
    print(f"{scenario.name}: processing gain {gain_db:.2f} dB")
    for label, runs in labels.items():
        summary_lines(label, runs, args.settle, args.seed)
        node_losses(runs, gain_db)
        cc_losses(runs, args.gate_half_m)
        if args.tail:
            tail_lines(runs, args.tail, args.after_frame)
    for pair in args.same:
        a, b = pair.split(":")
        same = [sum(x == y for x, y in zip(labels[a][s]["channels"], labels[b][s]["channels"],
                                           strict=True)) for s in labels[a]]  # fmt: skip
        print(f"\n{a} and {b}: frames with the same channels per seed: {same}")


if __name__ == "__main__":
    main()
