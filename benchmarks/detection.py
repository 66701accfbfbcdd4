"""Detection at the design false-alarm rate for the worst, typical and best node-channel pair
(the paper's Fig. 2), measured by the node DSP (crn_hil.dsp.detection_roc.measure_roc).

    python benchmarks/detection.py [--seeds 3] [--blocks 200] [--scenario paper]

Per seed and pair: the pair's mean SINR per sample and after integration, the processor's
own Pd at its design threshold, and the measured false-alarm rate per cell (with the
H0 cells counted); then the pooled false-alarm rate and the mean Pd of each pair.
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np

from crn_hil.dsp.detection_roc import measure_roc
from crn_hil.scenario_files import load_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--blocks", type=int, default=200)
    args = ap.parse_args()
    s = load_scenario(args.scenario)
    print(
        f"scenario {s.name}: design Pfa {s.detection.pfa:g} per cell, {args.blocks} H1 and "
        f"{args.blocks} H0 blocks per pair"
    )
    print(f"{'seed':>4} {'pair':>8} {'node':>4} {'ch':>3} {'SINR dB':>8} {'post dB':>8} "
          f"{'Pd':>6} {'Pfa/cell':>9} {'H0 cells':>9}")  # fmt: skip
    pds = defaultdict(list)
    alarms = cells_all = 0
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        roc = measure_roc(s, seed, blocks=args.blocks, reference_post_sinr_db=None)
        cells = round(1.0 / roc["pfa_floor"])
        for c in roc["cases"]:
            pds[c["case"]].append(c["design_pd"])
            alarms += round(c["design_pfa_cell"] * cells)
            cells_all += cells
            print(
                f"{seed:4d} {c['case']:>8} {c['node']:4d} {c['channel']:3d} "
                f"{c['sinr_db']:8.1f} {c['post_sinr_db']:8.1f} {c['design_pd']:6.3f} "
                f"{c['design_pfa_cell']:9.2e} {cells:9d}"
            )
    print(f"false alarms: {alarms} in {cells_all} H0 cells = {alarms / cells_all:.2e} per cell")
    for case, v in pds.items():
        print(f"{case}: mean Pd {np.mean(v):.3f} (min {np.min(v):.3f}, max {np.max(v):.3f})")


if __name__ == "__main__":
    main()
