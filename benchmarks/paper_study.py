"""The paper study: replays/paper.toml, an MC long run (loop profile) and the no-ordering study.

    python benchmarks/paper_study.py                 # 30 trials, as in the recipe
    python benchmarks/paper_study.py --trials 5      # a shorter look
    python benchmarks/paper_study.py --skip-no-ordering --mc-frames 3500 --mc-trials 3

    python benchmarks/paper_study.py --retable paper-summary.json   # reprint a saved one

Prints one table per study (the same table as `crn-hil simulate --study`) and the MC
convergence frames of the long run; writes the summaries next to --out.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from crn_hil.run.convergence import convergence_frame
from crn_hil.run.simulation import simulate_trials
from crn_hil.run.summary import build_summary, write_summary
from crn_hil.scenario_files import load_scenario
from crn_hil.study.recipe import load_study
from crn_hil.study.tables import format_table, study_headers, study_rows

REPO = Path(__file__).resolve().parent.parent
SETTLE = 150


def run_study(path: Path, trials: int | None, out: Path) -> dict:
    study = load_study(path)
    trials = trials or study.trials
    t = time.perf_counter()
    results = simulate_trials(study.scenario, study.policies, trials, study.seed, study.params)
    wall = time.perf_counter() - t
    summary = build_summary(study.scenario, study.seed, results)
    summary["study"] = study.to_dict() | {"trials": trials}
    write_summary(out, summary)
    print(
        f"\n## {path.relative_to(REPO)}: {trials} trials x {len(study.policies)} policies x "
        f"{study.scenario.run.frames} frames, seed {study.seed} ({wall:.0f} s wall)"
    )
    print(format_table(study_headers(SETTLE), study_rows(summary["runs"], SETTLE)))
    print(f"summary: {out}")
    return summary


def run_mc_long(frames: int, trials: int, seed: int, out: Path) -> None:
    # the paper's straight path leaves the nodes' unambiguous range long before 3500 frames
    # (the scenario refuses it); the loop profile keeps the target over the area
    study = load_study(REPO / "replays" / "paper.toml")
    scenario = load_scenario("loop").with_frames(frames)
    t = time.perf_counter()
    results = simulate_trials(scenario, ["mc"], trials, seed, study.params)
    wall = time.perf_counter() - t
    write_summary(out, build_summary(scenario, seed, results))
    print(f"\n## MC long run: {trials} trials x {frames} frames, seed {seed} ({wall:.0f} s wall)")
    for r in results:
        pf = r.per_frame
        coll = np.asarray(pf["collisions"])
        regret = np.asarray(pf["regret"])
        opt = np.asarray(pf["optimal_utility"])
        print(
            f"trial {r.trial}: convergence_frame = {r.extras['convergence_frame']}, "
            f"collisions after frame 2600: {int(coll[2600:].sum())}, "
            f"mean regret frames <2500: {regret[:2500].mean():.4g}, "
            f"last 300: {regret[-300:].mean():.4g} "
            f"(regret fraction {regret[-300:].sum() / np.sum(opt[-300:]):.3f})"
        )


def retable(path: Path) -> None:
    """Reprint a saved summary's table, convergence recomputed with crn_hil.run.convergence."""
    summary = json.loads(path.read_text())
    for r in summary["runs"]:
        u = np.sum(10 ** (np.asarray(r["sinr_true_db"], dtype=float) / 10), axis=1)
        r["convergence_frame"] = convergence_frame(u, u + np.asarray(r["regret"]))
    print(f"\n## {path} (convergence recomputed)")
    print(format_table(study_headers(SETTLE), study_rows(summary["runs"], SETTLE)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=None, help="override the recipes' trials")
    ap.add_argument("--mc-frames", type=int, default=3500)
    ap.add_argument("--mc-trials", type=int, default=3)
    ap.add_argument("--skip-paper", action="store_true")
    ap.add_argument("--skip-mc", action="store_true")
    ap.add_argument("--skip-no-ordering", action="store_true")
    ap.add_argument("--out", type=Path, default=Path("."), help="directory for summaries")
    ap.add_argument("--retable", type=Path, nargs="*", help="only reprint saved summaries")
    args = ap.parse_args()
    if args.retable:
        for path in args.retable:
            retable(path)
        return
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.skip_paper:
        run_study(REPO / "replays" / "paper.toml", args.trials, args.out / "paper-summary.json")
    if not args.skip_mc:
        run_mc_long(args.mc_frames, args.mc_trials, 0, args.out / "mc-long-summary.json")
    if not args.skip_no_ordering:
        run_study(
            REPO / "replays" / "no-ordering.toml",
            args.trials,
            args.out / "no-ordering-summary.json",
        )


if __name__ == "__main__":
    main()
