"""What the nodes and the CC do in a run's first frames: every detection and the fused error.

    python benchmarks/first_frames.py --seed 26 --policy c-etc --frames 4
    python benchmarks/first_frames.py --seed 26 --policy c-etc --frames 251 --show 2 --at 150,250

Per frame: each detecting node's dwell mode, measured range, sine of the angle off its beam
and that sine's sigma, the beam's pointing, and the two-way beam gain towards the true
target (from the emulator's truth: 1 on boresight, below about 0.03 outside the main lobe);
then the CC's position error and NEES (the summary's ``nees``). Detections are printed for
the first ``--show`` frames (default: all), and the CC's error again at the ``--at`` frames.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from crn_hil.run.engine import run_trial
from crn_hil.scenario_files import load_scenario


class Frames:
    def __init__(self) -> None:
        self.records: list = []

    def on_frame(self, rec) -> None:
        self.records.append(rec)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--policy", default="c-etc")
    ap.add_argument("--seed", type=int, default=26)
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--show", type=int, default=None, help="frames whose detections to print")
    ap.add_argument("--at", default="", help="comma-separated frames: the CC's error there")
    args = ap.parse_args()
    s = load_scenario(args.scenario).with_frames(args.frames)
    w = Frames()
    pf = run_trial(s, args.policy, seed=args.seed, observer=w).per_frame
    print(f"scenario {s.name}, policy {args.policy}, seed {args.seed}")
    for rec in w.records[: args.show]:
        truth = rec.emulated.truth
        for e in rec.estimates:
            if not e.detected:
                continue
            print(
                f"frame {rec.frame} node {e.node} {e.dwell_mode:>6}: range {e.range_m:9.2f} m "
                f"(true {truth.ranges_m[e.node]:9.2f}), sin angle {e.sin_angle:+.4f} "
                f"(sigma {e.sin_angle_sigma:.2e}), "
                f"pointing {math.degrees(e.pointing_rad):7.2f} deg, "
                f"beam gain to target {truth.beam_gain[e.node]:.2e} "
                f"({10 * np.log10(truth.beam_gain[e.node]):.1f} dB)"
            )
        print(
            f"frame {rec.frame}: CC error {pf['position_error_m'][rec.frame]:.2f} m, "
            f"NEES {pf['nees'][rec.frame]:.3g}"
        )
    for k in (int(x) for x in args.at.split(",") if x):
        print(f"frame {k}: CC error {pf['position_error_m'][k]:.2f} m")


if __name__ == "__main__":
    main()
