"""Node measurements against truth and the Cramer-Rao bounds, binned by post-integration SINR.

    python benchmarks/physics_table.py [--seeds 3] [--frames 700] [--scenario paper]
                                       [--policy random]

For every node and frame (the random policy by default: its matchings visit every
node-channel pair): detection, |gamma_hat - gamma| (dB) where detected, and the range,
radial-velocity and angle errors against sigma = 0.39 x cell / sqrt(post SINR) for range
and velocity and the monopulse bound for the sine of the angle off the beam
(crn_hil.rf.radar_equation). The truth is the emulator's: the received post SINR = true
per-sample SINR x two-way beam gain x processing gain (collisions included), the angle
sin(true bearing - pointing of the beam). "ratio" is RMS(error) / RMS(bound) in the bin;
"mean z^2" is mean((error / bound)^2) (1 for an efficient unbiased estimator); "bias" is
mean(error) / RMS(bound); "gross" is the fraction of detections with an error beyond one
resolution cell in range (c / 2 fs), radial velocity (lambda / (2 dwell)) or angle
(lambda / D, the beam's first null).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from crn_hil.rf import antenna
from crn_hil.rf.geometry import make_geometry
from crn_hil.rf.radar_equation import processing_gain, range_crb_m, sin_angle_crb, velocity_crb_mps
from crn_hil.run.engine import run_trial
from crn_hil.scenario_files import load_scenario

BINS_DB = ((-90, 10), (10, 13), (13, 16), (16, 20), (20, 30), (30, 40), (40, 90), (13, 90))


class Collect:
    def __init__(self, scenario, seed):
        self.s = scenario
        self.nodes = make_geometry(scenario, seed).nodes_m
        self.rows = []

    def on_frame(self, rec) -> None:
        s, t = self.s, rec.emulated.truth
        for e in rec.estimates:
            m = e.node
            d = t.target_m - self.nodes[m]
            r = float(np.hypot(*d))
            vr = float(d @ t.target_velocity_mps) / r
            u = math.sin(math.atan2(d[1], d[0]) - e.pointing_rad)
            g = float(t.chosen_sinr[m] * t.beam_gain[m])
            lam = s.wavelength_m(e.channel)
            post = g * processing_gain(s)
            row = [g, post, float(t.collided[m]), float(e.collided), float(e.detected)]
            row += [
                float(range_crb_m(s, post)),
                float(velocity_crb_mps(s, post, lam)),
                float(sin_angle_crb(s, post, lam)),
                s.range_bin_m,
                lam / (2 * s.radar.dwell_pulses * s.radar.pri_s),
                lam / antenna.aperture_m(s),
            ]
            if e.detected:
                row += [
                    10 * math.log10(g) - e.sinr_db,
                    e.range_m - float(t.ranges_m[m]),
                    e.radial_velocity_mps - vr,
                    e.sin_angle - u,
                ]
            else:
                row += [math.nan] * 4
            self.rows.append(row)


def _table(a: np.ndarray) -> None:
    post, coll_true, det = a[:, 1], a[:, 2] > 0, a[:, 4] > 0
    crb, cell, err = a[:, 5:8], a[:, 8:11], a[:, 12:15]
    pdb = 10 * np.log10(post)
    names = ("range (m)", "radial velocity (m/s)", "sin angle")
    print(
        f"{'post SINR bin':>14} {'n':>6} {'det':>6} {'gross':>6} "
        + " ".join(f"{n[:14]:>24}" for n in names)
    )
    print(f"{'':>35}" + " ".join(f"{'ratio  mean z^2   bias':>24}" for _ in names))
    notes = []
    for lo, hi in BINS_DB:
        inb = (pdb >= lo) & (pdb < hi) & ~coll_true
        ok = inb & det
        if not ok.any():
            continue
        gross = np.any(np.abs(err[ok]) > cell[ok], axis=1).mean()
        cells = []
        for j in range(3):
            e, b = err[ok, j], crb[ok, j]
            ratio = np.sqrt(np.mean(e**2)) / np.sqrt(np.mean(b**2))
            z2 = np.mean((e / b) ** 2)
            bias = np.mean(e) / np.sqrt(np.mean(b**2))
            cells.append(f"{ratio:8.2f} {z2:9.2f} {bias:+6.2f}")
        label = f"[{lo}, {hi}) dB" if lo > -90 else f"< {hi} dB"
        label = label if (lo, hi) != (13, 90) else ">= 13 dB all"
        print(f"{label:>14} {inb.sum():6d} {det[inb].mean():6.3f} {gross:6.3f} " + " ".join(cells))
        if gross > 0 and lo > -90:
            notes.append((label, ok))
    is_gross = np.any(np.abs(err) > cell, axis=1)
    for label, ok in notes:
        core = ok & ~is_gross
        ratios = np.sqrt(np.mean(err[core] ** 2, axis=0) / np.mean(crb[core] ** 2, axis=0))
        print(
            f"{label}: without its {np.sum(ok & is_gross)} gross errors, ratio "
            + " / ".join(f"{r:.2f}" for r in ratios)
            + " (range / radial velocity / sin angle)"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--policy", default="random")
    args = ap.parse_args()
    s = load_scenario(args.scenario)
    if args.frames:
        s = s.with_frames(args.frames)
    rows = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        c = Collect(s, seed)
        run_trial(s, args.policy, seed=seed, observer=c)
        rows += c.rows
    a = np.array(rows)
    coll_true, coll_flag, det = a[:, 2] > 0, a[:, 3] > 0, a[:, 4] > 0
    derr = a[:, 11]
    strong = det & (10 * np.log10(a[:, 1]) >= 13)
    print(
        f"scenario {s.name}, policy {args.policy}, seeds {args.first_seed}.."
        f"{args.first_seed + args.seeds - 1}, {s.run.frames} frames: {len(a)} node-frames"
    )
    print(
        f"detected {det.mean():.4f}; median |gamma_hat - gamma| where detected "
        f"{np.median(np.abs(derr[det])):.3f} dB, at post SINR >= 13 dB "
        f"{np.median(np.abs(derr[strong])):.3f} dB (mean error {np.mean(derr[strong]):+.3f} dB); "
        f"median true post SINR {10 * np.log10(np.median(a[:, 1])):.2f} dB; collisions true "
        f"{coll_true.sum()}, flagged {coll_flag.sum()}, "
        f"flagged & true {(coll_true & coll_flag).sum()}"
    )
    _table(a)


if __name__ == "__main__":
    main()
