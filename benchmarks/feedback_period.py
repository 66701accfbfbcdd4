"""H-ETP's feedback period against regret, error and the nodes' own tracks.

    python benchmarks/feedback_period.py [--scenario manoeuvre] [--seeds 5]
                                         [--periods 1,2,5,10,25,100] [--after 150]

Per (feedback period F, send_velocity) over the seeds: the median regret fraction
(sum of regret / sum of optimal utility), the mean regret fraction after the commit, the
mean CC position error over frames >= ``--after``, F_a(K), and the nodes' own tracks
(fraction of node-frames searching or cued, track losses per run). The same seeds for
every row, so rows are paired; ETP (no position feedback) and C-ETP are printed beside.
"""

from __future__ import annotations

import argparse

import numpy as np

from crn_hil.policies.etc_exploration import LIST_KIND
from crn_hil.run.engine import run_trial
from crn_hil.scenario_files import load_scenario


class Watch:
    def __init__(self):
        self.commit: int | None = None
        self.modes: list[str] = []
        self.last = []

    def on_frame(self, rec) -> None:
        if self.commit is None and any(
            m.kind == LIST_KIND and m.value_count == 1 for m in rec.inbox
        ):
            self.commit = rec.frame
        self.modes += [e.dwell_mode for e in rec.estimates]
        self.last = rec.estimates


def _row(s, policy: str, params: dict, seeds, after: int) -> list[float]:
    frac, frac_after, err, fa, search, cue, losses = ([] for _ in range(7))
    for seed in seeds:
        w = Watch()
        pf = run_trial(s, policy, seed=seed, params=params, observer=w).per_frame
        regret = np.array(pf["regret"])
        chosen = np.sum(10 ** (np.array(pf["sinr_true_db"], dtype=float) / 10), axis=1)
        frac.append(regret.sum() / (regret + chosen).sum())
        c = w.commit if w.commit is not None else len(regret)
        tail = slice(c, None)
        frac_after.append(regret[tail].sum() / max((regret + chosen)[tail].sum(), 1e-300))
        err.append(float(np.mean(pf["position_error_m"][after:])))
        fa.append(np.sum(pf["feedback_values"]) / (s.network.nodes * len(regret)))
        modes = np.array(w.modes)
        search.append(np.mean(modes == "search"))
        cue.append(np.mean(modes == "cue"))
        losses.append(sum(e.track_losses for e in w.last))
    return [np.median(frac), np.mean(frac_after), np.mean(err), np.mean(fa),
            np.mean(search), np.mean(cue), np.mean(losses)]  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="manoeuvre")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--periods", default="1,2,5,10,25,100")
    ap.add_argument("--after", type=int, default=150)
    args = ap.parse_args()
    s = load_scenario(args.scenario)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    print(f"scenario {s.name}, {s.run.frames} frames, seeds {seeds.start}..{seeds.stop - 1}")
    print(
        f"{'policy':>22} {'regret_frac_med':>15} {'after_commit':>12} {'err m':>8} "
        f"{'F_a(K)':>7} {'search':>6} {'cue':>6} {'losses':>6}"
    )
    rows = [
        (f"h-etp F={f} v={v}", "h-etp", {"feedback_period": f, "send_velocity": v})
        for v in (0, 1)
        for f in (int(x) for x in args.periods.split(","))
    ]
    rows += [("etp", "etp", {}), ("c-etp", "c-etp", {})]
    for label, policy, params in rows:
        r = _row(s, policy, params, seeds, args.after)
        print(
            f"{label:>22} {r[0]:15.4f} {r[1]:12.4f} {r[2]:8.3f} {r[3]:7.3f} "
            f"{r[4]:6.3f} {r[5]:6.3f} {r[6]:6.1f}"
        )


if __name__ == "__main__":
    main()
