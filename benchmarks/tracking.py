"""CC tracking accuracy and the nodes' own tracks, per policy.

    python benchmarks/tracking.py [--seeds 10] [--policy oracle --policy random]
                                  [--scenario paper] [--after 150] [--param h-etp.KEY=VALUE]

Per seed and policy: mean and 95th percentile of the per-frame CC position error (m) over
frames >= ``--after``, the fraction of node-frames fused by the EKF, collisions per frame,
the mean true per-sample SINR of the chosen channels, and the nodes' own tracks: the
fraction of node-frames aimed by a search (``search``) or at a policy's fix (``cue``), the
mean two-way beam loss towards the true target (dB), the track losses and acquisitions
summed over the nodes (from the last estimate of each node). Then per policy the mean
over seeds and, against the first policy, the geometric mean of the per-seed ratio of
mean errors with the seeds on which the policy is worse.
"""

from __future__ import annotations

import argparse

import numpy as np

from crn_hil.run.engine import run_trial
from crn_hil.scenario_files import load_scenario


class NodeTracks:
    def __init__(self):
        self.used = self.total = 0
        self.modes: list[str] = []
        self.gain: list[float] = []
        self.last = []

    def on_frame(self, rec) -> None:
        self.used += rec.state.detections
        self.total += len(rec.estimates)
        self.modes += [e.dwell_mode for e in rec.estimates]
        self.gain += rec.emulated.truth.beam_gain.tolist()
        self.last = rec.estimates


def _params(items: list[str]) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for item in items:
        key, _, value = item.partition("=")
        pol, _, name = key.partition(".")
        out.setdefault(pol, {})[name] = value
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--policy", action="append", default=None)
    ap.add_argument("--after", type=int, default=150)
    ap.add_argument("--param", action="append", default=[])
    args = ap.parse_args()
    s = load_scenario(args.scenario)
    policies = args.policy or ["oracle", "random"]
    params = _params(args.param)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    print(f"scenario {s.name}, {s.run.frames} frames, error averaged over frames >= {args.after}")
    print(
        f"{'policy':>8} {'seed':>5} {'mean err m':>11} {'p95 err m':>10} {'fused':>6} "
        f"{'coll/frame':>10} {'mean gamma dB':>13} {'search':>6} {'cue':>6} "
        f"{'beam dB':>7} {'losses':>6} {'acq':>4}"
    )
    summary = {}
    for pol in policies:
        errs, losses = [], []
        for seed in seeds:
            obs = NodeTracks()
            pf = run_trial(s, pol, seed=seed, params=params.get(pol), observer=obs).per_frame
            e = np.array(pf["position_error_m"][args.after :])
            g = np.array(pf["sinr_true_db"], dtype=float)
            coll = np.mean(pf["collisions"])
            modes = np.array(obs.modes)
            lost = sum(x.track_losses for x in obs.last)
            acq = sum(x.acquisitions for x in obs.last)
            errs.append(e.mean())
            losses.append(lost)
            print(
                f"{pol:>8} {seed:5d} {e.mean():11.4f} {np.percentile(e, 95):10.4f} "
                f"{obs.used / obs.total:6.3f} {coll:10.3f} "
                f"{10 * np.log10(np.mean(10 ** (g / 10))):13.2f} "
                f"{np.mean(modes == 'search'):6.3f} {np.mean(modes == 'cue'):6.3f} "
                f"{-10 * np.log10(np.mean(obs.gain)):7.2f} {lost:6d} {acq:4d}"
            )
        summary[pol] = (np.array(errs), np.array(losses))
    ref_pol, (ref, _) = policies[0], summary[policies[0]]
    for pol, (errs, losses) in summary.items():
        ratio = errs / ref
        print(
            f"{pol}: mean over {len(errs)} seeds {np.mean(errs):.4f} m "
            f"(min {np.min(errs):.4f}, max {np.max(errs):.4f}); track losses per run "
            f"{np.mean(losses):.1f}; error / {ref_pol}: geometric mean "
            f"{np.exp(np.mean(np.log(ratio))):.3f}, worse on {np.sum(ratio > 1)} of {len(errs)}"
        )


if __name__ == "__main__":
    main()
