"""Where in-process trials' time goes: wall time per frame of each stage of the engine.

    python benchmarks/core_breakdown.py [--policy h-etp] [--seed 1] [--scenario paper]
    python benchmarks/core_breakdown.py --policy all     # the 7 policies in one batch

Wraps (for this process only) the emulator's step, the interference source, the batched
node DSP, the nodes' own-track updates, the nodes' commands (channel choice and their own
track's aim), the CC's step (EKF + policy) and the metrics with timers, runs one trial of
the policy (or of every policy, stepping together in the batched engine on one seed) and
prints seconds and ms per frame of one run per stage; "other" is the rest of the engine
loop. The timers add a few microseconds per call.
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import crn_hil.run.engine as engine
from crn_hil.dsp.node_processing import NodeProcessor
from crn_hil.policies import policy_ids
from crn_hil.rf.emulator import Emulator
from crn_hil.rf.interference import SynthesizedInterference
from crn_hil.run.coordinator import Coordinator
from crn_hil.run.node import Node
from crn_hil.scenario_files import load_scenario
from crn_hil.tracking.local import LocalTrack

SPENT: dict[str, float] = defaultdict(float)


def _timed(owner, name: str, label: str) -> None:
    inner = getattr(owner, name)

    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            SPENT[label] += time.perf_counter() - t0

    setattr(owner, name, wrapper)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--policy", default="h-etp")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    scenario = load_scenario(args.scenario)
    _timed(SynthesizedInterference, "frame", "interference tape (synthesis)")
    _timed(Emulator, "step", "emulator step (incl. the tape when not yet drawn)")
    _timed(NodeProcessor, "process_many", "node DSP (batched calls)")
    _timed(LocalTrack, "observe", "own-track updates")
    _timed(Node, "command", "node command (channel choice, own track's aim)")
    _timed(Coordinator, "step", "CC step (EKF + policy)")
    _timed(engine, "frame_metrics", "metrics")
    pids = policy_ids() if args.policy == "all" else [args.policy]
    runs = [engine.RunInputs(scenario, pid, args.seed) for pid in pids]
    t0 = time.perf_counter()
    engine.run_batch(runs)
    total = time.perf_counter() - t0
    frames = scenario.run.frames * len(runs)  # run-frames
    print(f"scenario {scenario.name}, policy {args.policy} ({len(runs)} runs in one batch), "
          f"seed {args.seed}, {scenario.run.frames} frames; ms per frame of one run")  # fmt: skip
    print(f"{'total':52s} {total:7.3f} s {1e3 * total / frames:7.3f} ms/frame")
    for label, s in SPENT.items():
        print(f"{label:52s} {s:7.3f} s {1e3 * s / frames:7.3f} ms/frame")
    nested = ("interference",)
    other = total - sum(v for k, v in SPENT.items() if not k.startswith(nested))
    label = "other (engine loop; the oracle's look-ahead tape)"
    print(f"{label:52s} {other:7.3f} s {1e3 * other / frames:7.3f} ms/frame")


if __name__ == "__main__":
    main()
