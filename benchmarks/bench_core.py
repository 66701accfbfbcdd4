"""Speed of the in-process core: one default-scenario trial, frames per second vs real time.

    python benchmarks/bench_core.py [--repeats 5] [--policy oracle] [--seed 1] [--scenario paper]

Runs the whole lockstep trial (emulator with interference tape, node DSP from IQ, EKF,
policy, metrics) ``--repeats`` times and prints each run's frames/s and the ratio to real
time (one frame = 512 PRIs = 52.4288 ms), then the median and best. The machine is shared
(2 cores, other jobs): report the median and say what else was running.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from crn_hil.run.engine import run_trial
from crn_hil.scenario_files import load_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--policy", default="oracle")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    scenario = load_scenario(args.scenario)
    frames = scenario.run.frames
    real_ms = scenario.frame_s * 1e3
    r = scenario.radar
    print(
        f"scenario {scenario.name}: {scenario.network.nodes} nodes, {scenario.channels.count} "
        f"channels, {frames} frames, dwell {r.dwell_pulses} pulses, gate {r.gate_samples} "
        f"samples; policy {args.policy}; real time {real_ms:.4f} ms/frame; "
        f"load average {os.getloadavg()[0]:.2f}"
    )
    rates, cpu_rates = [], []
    for i in range(args.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        run_trial(scenario, args.policy, seed=args.seed)
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        rates.append(frames / dt)
        cpu_rates.append(frames / dc)
        print(
            f"run {i}: {dt:.3f} s wall, {frames / dt:.1f} frames/s, {1e3 * dt / frames:.3f} "
            f"ms/frame, {real_ms * frames / (1e3 * dt):.1f}x real time "
            f"(CPU {dc:.3f} s, {real_ms * frames / (1e3 * dc):.1f}x)"
        )
    med, best = statistics.median(rates), max(rates)
    print(
        f"median {med:.1f} frames/s = {real_ms * med / 1e3:.1f}x real time; "
        f"best {best:.1f} frames/s = {real_ms * best / 1e3:.1f}x real time "
        f"(requirement: >= 20x); by process CPU time: median "
        f"{real_ms * statistics.median(cpu_rates) / 1e3:.1f}x"
    )


if __name__ == "__main__":
    main()
