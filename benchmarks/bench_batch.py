"""The batched engine against one run at a time, as whole commands, side by side.

    python benchmarks/bench_batch.py [--recording RUN.mcap] [--rounds N] [--frames N]
                                     [--simulate]
    python benchmarks/bench_batch.py --no-replays --study replays/paper-study.toml

Per round, in turn: the seven policies replayed by seven ``crn-hil replay RUN.mcap
--policy ID`` commands, then ``crn-hil replay RUN.mcap --policy all --workers 1`` (the
batched engine in one process), the same with ``--batch 1`` (one policy after the other,
the unbatched path) and with ``--workers 2`` (the policies cut 4 + 3 over two local
worker processes, each batched). ``--simulate`` adds ``crn-hil simulate --scenario
paper --policy all`` with ``--workers 1`` and ``--workers 2`` (the recording's frame
count, seed 0). ``--frames N``: every command on the first N frames. Each line gives the
wall and CPU time (user + system of the command and the children it waited for: the tape
reader and the workers included), its peak RSS (the largest process) and the aggregate
real-time factor: 7 x frames x frame time / wall time. The ratio against the batched
command is taken round by round. The replays' summaries are compared run by run, and the
two simulations' summaries byte for byte: they must be the same bytes.

``--study RECIPE`` (e.g. replays/paper-study.toml) also runs ``crn-hil report RECIPE``
from scratch (its recordings in a new temporary directory) batched and with ``--batch 1``,
and compares the study summaries byte for byte (``--study-batched-only``: the batched one
alone). Each needs about 5 GiB of disk for its recordings.

Without ``--recording`` the script first records the default scenario (700 frames)
in-process into a temporary directory. Wall-clock numbers depend on the machine and on
what else runs on it: the load average is printed before and after; on a shared machine
the CPU times are the steadier figure.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_startup import crn_hil

POLICIES = ("oracle", "c-etc", "c-etp", "h-etp", "etp", "mc", "random")


class Child:
    """One command, reaped here with its own resource usage (and its children's)."""

    @staticmethod
    def run(argv: list[str], cwd: Path | None = None) -> tuple[float, float, float, str]:
        t0 = time.perf_counter()
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=cwd)
        out = proc.stdout.read()
        err = proc.stderr.read()
        _, status, use = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode:
            sys.exit(f"{' '.join(argv)} failed ({proc.returncode}): {err.decode()[-500:]}")
        return wall, use.ru_utime + use.ru_stime, use.ru_maxrss / 1024, out.decode()


def runs_of(path: Path) -> dict[str, str]:
    """Each run of a summary as its own canonical bytes, by policy."""
    return {
        r["policy"]: json.dumps(r, sort_keys=True) for r in json.loads(path.read_text())["runs"]
    }


def replay_round(
    cli: list[str], rec: Path, tmp: Path, frames: int | None, simulate: bool
) -> dict[str, tuple[float, float, float]]:
    """One round: the seven single replays (summed; peak = the largest), --policy all
    batched, with --batch 1 and on two workers (and ``simulate``: two simulations);
    checks the summaries agree."""
    cut = [] if frames is None else ["--frames", str(frames)]
    base = [*cli, "replay", str(rec), "--quiet", "--force", *cut]
    singles, single_runs = [0.0, 0.0, 0.0], {}
    for pid in POLICIES:
        out = tmp / f"one-{pid}.json"
        wall, cpu, rss, _ = Child.run([*base, "--policy", pid, "--summary-json", str(out)])
        singles = [singles[0] + wall, singles[1] + cpu, max(singles[2], rss)]
        single_runs |= runs_of(out)
    got = {"7 single replays": tuple(singles)}
    for i, (label, extra) in enumerate(
        (
            ("--policy all (batched)", ["--workers", "1"]),
            ("--policy all --batch 1", ["--workers", "1", "--batch", "1"]),
            ("--policy all --workers 2", ["--workers", "2"]),
        )
    ):
        out = tmp / f"all{i}.json"
        got[label] = Child.run([*base, "--policy", "all", "--summary-json", str(out), *extra])[:3]
        if runs_of(out) != single_runs:
            sys.exit(f"{label}: its runs are not the single replays' bytes")
    if simulate:
        sim = [*cli, "simulate", "--scenario", "paper", "--policy", "all", "--quiet", "--force"]
        sim += cut or ["--frames", str(_frames(rec))]
        docs = set()
        for w in ("1", "2"):
            out = tmp / f"sim{w}.json"
            got[f"simulate --workers {w}"] = Child.run(
                [*sim, "--workers", w, "--summary-json", str(out)]
            )[:3]
            docs.add(out.read_bytes())
        if len(docs) != 1:
            sys.exit("simulate: --workers 2 did not write the summary of --workers 1")
    return got


def _frames(rec: Path) -> int:
    from crn_hil.io.log.reader import open_run_log

    return open_run_log(rec).scenario.run.frames


def study(cli: list[str], recipe: Path, tmp: Path, unbatched: bool) -> None:
    """The recipe from scratch, batched and (``unbatched``) with --batch 1, its summaries
    compared."""
    text = recipe.read_text()
    sums = {}
    ways = [("batched", []), ("--batch 1", ["--batch", "1"])][: 2 if unbatched else 1]
    for label, extra in ways:
        work = tmp / f"study{len(extra)}"
        work.mkdir()
        copy = work / recipe.name
        # the recordings into the new directory: from scratch, nothing reused
        copy.write_text(re.sub(r"(?m)^recordings = .*$", 'recordings = "recordings"', text))
        out = work / "report"
        # run from its directory, so both summaries name the recipe by the same path
        argv = [*cli, "report", copy.name, "--out", "report", "--quiet", *extra]
        wall, cpu, rss, _ = Child.run(argv, cwd=work)
        print(f"report {recipe.name} {label:10s} wall {wall:7.1f} s  cpu {cpu:7.1f} s  "
              f"peak RSS {rss:7.1f} MiB", flush=True)  # fmt: skip
        sums[label] = {p.name: p.read_bytes() for p in sorted((out / "summaries").glob("*.json"))}
    if unbatched:
        same = sums["batched"] == sums["--batch 1"]
        print(f"study summaries byte-identical: {same} ({len(sums['batched'])} files)")


def replays(
    cli: list[str], rec: Path, tmp: Path, n_rounds: int, cut: int | None, simulate: bool
) -> None:
    """The replay rounds and their table."""
    from crn_hil.io.log.reader import open_run_log

    log = open_run_log(rec)
    frames, frame_s = cut or log.scenario.run.frames, log.scenario.frame_s
    simulated = len(POLICIES) * frames * frame_s
    rounds = [replay_round(cli, rec, tmp, cut, simulate) for _ in range(n_rounds)]
    print(f"{rec}: {frames} frames of {frame_s * 1e3:.4f} ms; 7 policies = {simulated:.1f} s")
    head = ("wall s", "cpu s", "x real (wall)", "x real (cpu)", "peak MiB", "wall / batched")
    print(f"{'':26s} {head[0]:>8s} {head[1]:>8s} {head[2]:>14s} {head[3]:>13s} "
          f"{head[4]:>9s} {head[5]:>15s}")  # fmt: skip
    batched = "--policy all (batched)"
    for label in rounds[0]:
        wall = statistics.median(r[label][0] for r in rounds)
        cpu = statistics.median(r[label][1] for r in rounds)
        rss = max(r[label][2] for r in rounds)
        ratio = statistics.median(r[label][0] / r[batched][0] for r in rounds)
        print(f"{label:26s} {wall:8.2f} {cpu:8.2f} {simulated / wall:13.1f}x "
              f"{simulated / cpu:12.1f}x {rss:9.1f} {ratio:14.2f}x")  # fmt: skip
    print("summaries: the batched runs, --batch 1, --workers 2 and the single replays are the "
          "same bytes" + ("; so are the two simulations'" if simulate else ""))  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recording", type=Path, default=None)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--frames", type=int, default=None, help="the first N frames only")
    ap.add_argument("--simulate", action="store_true", help="also simulate, 1 and 2 workers")
    ap.add_argument("--study", type=Path, default=None, metavar="RECIPE")
    ap.add_argument("--study-batched-only", action="store_true", help="skip its --batch 1 run")
    ap.add_argument("--no-replays", action="store_true", help="skip the replay comparison")
    args = ap.parse_args()
    cli = crn_hil()
    print(f"load average before: {os.getloadavg()}")
    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp_s:
        tmp = Path(tmp_s)
        if not args.no_replays:
            rec = args.recording
            if rec is None:
                rec = tmp / "paper.mcap"
                Child.run([*cli, "record", "--inproc", "--quiet", "--out", str(rec)])
            replays(cli, rec, tmp, args.rounds, args.frames, args.simulate)
        if args.study is not None:
            study(cli, args.study.resolve(), tmp, not args.study_batched_only)
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
