"""Interference calibration: per trial, the offset solved so the median true SINR over
nodes x channels x frames equals the scenario's target where ``sinr_reference`` reads it
(the default: 12 dB after integration, at the detector).

    python benchmarks/calibration.py [--seeds 5] [--scenario paper]

Prints per seed the offset, the median true post-integration SINR (per-sample SINR times
the processing gain) and the median per-sample SINR over the calibration window, the
spread of the channels' mean interference, and the 10th..90th percentiles after
integration.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from crn_hil.rf.geometry import make_geometry
from crn_hil.rf.interference import SynthesizedInterference, true_echo_power
from crn_hil.rf.radar_equation import processing_gain
from crn_hil.scenario_files import load_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=1)
    args = ap.parse_args()
    s = load_scenario(args.scenario)
    inter = s.interference
    gain_db = 10 * math.log10(processing_gain(s))
    window = inter.calibration_frames
    print(
        f"scenario {s.name}: target median SINR {inter.median_sinr_db} dB "
        f"({inter.sinr_reference}); processing gain {gain_db:.2f} dB; window {window} frames"
    )
    print(
        "seed  offset_dB  median_post_dB  median_per_sample_dB  mean_interference_spread_dB  "
        "p10..p90_post_dB"
    )
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        geo = make_geometry(s, seed)
        src = SynthesizedInterference(s, seed, geo)
        frames = min(window, s.run.frames)
        echo = true_echo_power(s, geo, frames)  # (K, M, N)
        levels = src.levels_w[:, :frames]
        inter_w = levels.T[:, None, :] * src.node_gain[None, :, :]  # (K, M, N)
        gamma_db = 10 * np.log10(echo / (inter_w + s.noise_power_w))
        level_db = 10 * np.log10(levels.mean(axis=1))  # mean interference per channel
        p10, p90 = np.percentile(gamma_db + gain_db, [10, 90])
        med = float(np.median(gamma_db))
        print(
            f"{seed:4d}  {src.offset_db:9.2f}  {med + gain_db:14.3f}  {med:20.3f}  "
            f"{level_db.max() - level_db.min():27.1f}  {p10:.1f}..{p90:.1f}"
        )


if __name__ == "__main__":
    main()
