"""A small study here and on a Dask cluster of this machine (loopback), side by side.

    python benchmarks/bench_cluster.py [--trials N] [--frames K] [--rounds R] [--workers W]

Starts ``dask scheduler`` and ``dask worker`` (the README's multi-machine commands, every
address 127.0.0.1; ``W`` worker processes of one thread), then times whole commands, taking
turns round after round so a change in the machine's speed hits them alike:

* ``crn-hil simulate --study replays/paper.toml --trials N --frames K`` without and with
  ``--scheduler`` (the summaries must be the same bytes);
* ``crn-hil report RECIPE`` of a recipe of the same size (every policy replayed on each
  trial's recording, made afresh in every run) without and with ``--scheduler``, the
  recordings on the shared path and with ``--ship-recordings`` (the study summary must be
  the same bytes).

The first round on the cluster includes the workers' first imports of crn-hil, NumPy and
SciPy. On one machine the cluster has the same cores as the local run, so it is not faster:
the numbers show its overhead. Wall-clock numbers depend on what else runs on the machine
(the load average is printed before and after).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PORT = 8786

RECIPE = """scenario = "paper"
policies = ["oracle", "c-etc", "c-etp", "h-etp", "etp", "mc", "random"]
trials = {trials}
seed = 0
frames = {frames}
recordings = "recs"
record_policy = "h-etp"
settle_frame = 50
[detection]
blocks = 20
"""


def tool(name: str) -> str:
    """The ``name`` script beside this interpreter (the venv's), else on PATH."""
    script = Path(sys.executable).with_name(name)
    return str(script) if script.is_file() else shutil.which(name) or name


def timed(argv: list[str], cwd: Path) -> float:
    t0 = time.perf_counter()
    run = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    if run.returncode != 0:
        sys.exit(f"{' '.join(argv)} failed ({run.returncode}): {run.stderr.strip()[-800:]}")
    return wall


def start_cluster(workers: int, logs: Path) -> list[subprocess.Popen]:
    """The scheduler and the workers on 127.0.0.1 (their HTTP endpoints too), up."""
    loop = ["--host", "127.0.0.1", "--no-dashboard", "--dashboard-address", "127.0.0.1:0"]
    sched = subprocess.Popen(
        [tool("dask"), "scheduler", "--port", str(PORT), *loop],
        stdout=subprocess.DEVNULL, stderr=open(logs / "scheduler.log", "w"),
    )  # fmt: skip
    work = subprocess.Popen(
        [tool("dask"), "worker", f"tcp://127.0.0.1:{PORT}", "--nworkers", str(workers),
         "--nthreads", "1", *loop],
        stdout=subprocess.DEVNULL, stderr=open(logs / "worker.log", "w"),
    )  # fmt: skip
    from distributed import Client

    with Client(f"tcp://127.0.0.1:{PORT}", timeout=30, set_as_default=False) as client:
        client.wait_for_workers(workers, timeout=60)
    return [work, sched]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f}; {os.cpu_count()} CPUs", flush=True)
    address = f"tcp://127.0.0.1:{PORT}"
    crn = tool("crn-hil")
    study = [crn, "simulate", "--study", str(REPO / "replays" / "paper.toml"), "--quiet",
             "--trials", str(args.trials), "--frames", str(args.frames), "--force"]  # fmt: skip
    cases = {
        "simulate, local": (study, "summary.json"),
        "simulate, --scheduler": ([*study, "--scheduler", address], "summary.json"),
        "report, local": ([crn, "report", "r.toml", "--out", "out", "--quiet"], None),
        "report, --scheduler (shared path)": (
            [crn, "report", "r.toml", "--out", "out", "--quiet", "--scheduler", address], None),
        "report, --scheduler --ship-recordings": (
            [crn, "report", "r.toml", "--out", "out", "--quiet", "--scheduler", address,
             "--ship-recordings"], None),
    }  # fmt: skip
    times: dict[str, list[float]] = {name: [] for name in cases}
    with tempfile.TemporaryDirectory(prefix="bench-cluster-") as tmp:
        procs = start_cluster(args.workers, Path(tmp))
        try:
            for r in range(args.rounds):
                for i, (name, (argv, summary)) in enumerate(cases.items()):
                    run_dir = Path(tmp) / f"r{r}-{i}"  # a fresh recordings directory
                    run_dir.mkdir()
                    (run_dir / "r.toml").write_text(RECIPE.format(**vars(args)))
                    argv = argv + (["--summary-json", summary] if summary else [])
                    times[name].append(timed(argv, run_dir))
                    print(f"round {r}: {name}: {times[name][-1]:.2f} s", flush=True)
            same = {
                kind: {(Path(tmp) / f"r{r}-{i}" / rel).read_bytes()
                       for r in range(args.rounds) for i in idx}
                for kind, rel, idx in [("simulate", "summary.json", (0, 1)),
                                       ("report", "out/summaries/study-summary.json", (2, 3, 4))]
            }  # fmt: skip
        finally:
            for p in procs:
                p.terminate()
                p.wait(timeout=30)
    runs = args.trials * 7
    print(f"\n{runs} runs x {args.frames} frames (paper scenario); wall time of the whole "
          f"command, {args.rounds} rounds; cluster: {args.workers} workers x 1 thread")  # fmt: skip
    for name, xs in times.items():
        print(f"  {name:40s} min {min(xs):6.2f} s  median {statistics.median(xs):6.2f} s")
    for kind, blobs in same.items():
        print(f"  {kind} summaries identical across every run: {len(blobs) == 1}")
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
