"""A study's runs on a Dask cluster: connect, send batches, gather the results by key.

This is the one module that imports Dask (``dask.distributed``); the commands import it
only when ``--scheduler`` is given, so without it nothing here runs. What a worker runs is
in ``crn_hil.app.cluster_tasks``.

``simulate_runs`` sends a study's runs in batches (consecutive runs of the study's order,
``runs_per_task`` at a time; automatically about four tasks per worker thread, so a slow
task or a lost worker costs a fraction of the study) and ``RecipeCluster`` a report
recipe's jobs (one task per trial: record or reuse the recording, replay every policy on
it; one per group of in-process runs). The results are kept by their task's index as they
arrive and assembled in the local order, so the summary is the local one byte for byte
whichever worker finishes first. A task whose worker dies is run again on another worker
by the scheduler (until its workers have died once more than Dask's
``distributed.scheduler.allowed-failures``, 3 by default: then it is reported); a task that
raises is not retried, its error is the command's.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import math
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from crn_hil.app.cluster_tasks import (
    SHARE_MARK,
    ClusterSpec,
    environment,
    shared_trial_task,
    shipped_trial_task,
    sim_task,
    simulate_task,
)
from crn_hil.errors import SchedulerError

try:
    import dask
    from distributed import Client, KilledWorker, as_completed
    from distributed.comm.addressing import parse_address, parse_host_port
except ImportError as exc:  # the extra is not installed
    raise SchedulerError(
        f"--scheduler needs Dask's distributed scheduler ({exc}); install it with "
        "pip install 'crn-hil[dask]'"
    ) from None

if TYPE_CHECKING:
    from crn_hil.io.sigmf_files.interference import OpenedCaptures
    from crn_hil.run.metrics import TrialResult
    from crn_hil.run.simulation import RunSpec
    from crn_hil.scenario import Scenario

TASKS_PER_THREAD = 4  # a lost worker or a slow batch costs about 1/4 of a thread's share


def check_address(address: str) -> None:
    """Refuse what cannot be a scheduler's address (``tcp://HOST:PORT``, ``HOST:PORT``)."""
    try:
        _, loc = parse_address(address)
        host, port = parse_host_port(loc)
    except (ValueError, TypeError):
        host, port = None, None
    if not host or not port:
        raise SchedulerError(
            f"--scheduler {address!r} is not a scheduler address; give tcp://HOST:PORT "
            "(what `dask scheduler` prints, port 8786 by default)"
        )


class Cluster:
    """A connected Dask client and how to use it (``spec``)."""

    def __init__(self, client: Client, spec: ClusterSpec):
        self.client, self.spec = client, spec

    @property
    def threads(self) -> int:
        return max(1, sum(self.client.nthreads().values()))

    def map(
        self,
        fn: Callable,
        args: Sequence[tuple],
        *,
        name: str,
        progress: Callable[[int], None] | None = None,
        keep: Callable[[int, Any], Any] | None = None,
        prepare: Callable[[int, tuple], tuple] | None = None,
        in_flight: int | None = None,
    ) -> list:
        """``[fn(*a) for a in args]`` as Dask tasks; results by index, in ``args``' order.

        ``progress(i)`` when task i is done; ``keep(i, result)``: what is kept of it (the
        task's result is released on the cluster once kept); ``prepare(i, a)``: the
        arguments as submitted, made when the task is submitted (e.g. a file read);
        ``in_flight``: at most this many tasks submitted and not yet done (default: all)."""
        token = uuid.uuid4().hex[:8]  # task keys of this study alone, readable in a dashboard
        todo = iter(enumerate(args))
        index: dict[str, int] = {}
        results: dict[int, Any] = {}
        running = as_completed(loop=self.client.loop)

        def submit() -> None:
            i, a = next(todo)
            a = prepare(i, a) if prepare is not None else a
            future = self.client.submit(fn, *a, key=f"crn-hil-{name}-{i:05d}-{token}")
            index[future.key] = i
            running.add(future)

        for _ in range(min(in_flight or len(args), len(args))):
            submit()
        for future in running:
            i = index[future.key]
            result = _result(future, name, i, self.spec.address)
            results[i] = keep(i, result) if keep is not None else result
            future.release()
            if progress is not None:
                progress(i)
            if len(index) < len(args):
                submit()
        return [results[i] for i in range(len(args))]


def _result(future, name: str, i: int, address: str) -> Any:
    try:
        return future.result()
    except (asyncio.CancelledError, concurrent.futures.CancelledError):
        # the client lost the scheduler: Dask cancels every future it held
        raise SchedulerError(
            f"lost the Dask scheduler at {address} while {name} task {i} ran: check it and "
            "run the study again (a report reuses the recordings it made)"
        ) from None
    except KilledWorker:
        raise SchedulerError(
            f"{name} task {i} was running on each of the workers that died, one more than "
            "Dask's allowed-failures: see the workers' logs (memory limit?), then run the "
            "study again"
        ) from None
    except ModuleNotFoundError as exc:
        if (exc.name or "").partition(".")[0] != "crn_hil":
            raise
        raise SchedulerError(
            "a Dask worker cannot import crn_hil: install crn-hil (the client's version) in "
            "every worker's environment"
        ) from None


@contextlib.contextmanager
def _client_logs_quiet() -> Iterator[None]:
    """The client's own logs of a lost scheduler off: they repeat as tracebacks what the
    command reports in one ``error:`` line."""
    loggers = [logging.getLogger(name) for name in ("distributed.client", "distributed.utils")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


@contextlib.contextmanager
def connect(spec: ClusterSpec) -> Iterator[Cluster]:
    """A client of the scheduler at ``spec.address`` with at least one worker, closed on
    exit; a SchedulerError if it cannot be reached or has no worker within the timeout."""
    check_address(spec.address)
    t = spec.timeout_s
    with _client_logs_quiet():
        try:
            client = Client(spec.address, timeout=t, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise SchedulerError(
                f"cannot reach the Dask scheduler at {spec.address} within {t:g} s ({exc}); "
                "start one (`dask scheduler --host HOST`) and give the address it prints"
            ) from None
        try:
            yield _ready(client, spec)
        finally:
            client.close()


def _ready(client: Client, spec: ClusterSpec) -> Cluster:
    """``client`` once its scheduler has a worker (noted), as a ``Cluster``."""
    t = spec.timeout_s
    try:
        client.wait_for_workers(1, timeout=t)
    except TimeoutError:
        raise SchedulerError(
            f"the Dask scheduler at {spec.address} has no worker after {t:g} s; start "
            f"one on each machine: dask worker {spec.address}"
        ) from None
    cluster = Cluster(client, spec)
    if spec.note is not None:
        spec.note(
            f"note: runs on the Dask scheduler at {spec.address}: {len(client.nthreads())} "
            f"worker(s), {cluster.threads} thread(s)"
        )
    return cluster


def batches(runs: Sequence[RunSpec], size: int) -> list[list[RunSpec]]:
    """``runs`` cut into consecutive batches of ``size`` (the last may be shorter)."""
    return [list(runs[i : i + size]) for i in range(0, len(runs), size)]


def _capture_job(opened: OpenedCaptures | None) -> tuple[dict | None, list | None]:
    """The captures as a worker opens them: absolute paths (a worker's directory is not the
    client's), and the client's file records to compare with."""
    if opened is None:
        return None, None
    spec = opened.spec.to_dict()
    spec["captures"] = [str(Path(p).resolve()) for p in spec["captures"]]
    return spec, [f.info for f in opened.files]


def simulate_runs(
    spec: ClusterSpec,
    scenario: Scenario,
    runs: Sequence[RunSpec],
    interference: OpenedCaptures | None = None,
    progress: Callable[[int], None] | None = None,
    batch: int | None = None,
) -> tuple[list[TrialResult], list[tuple[int, int, dict[str, Any]]]]:
    """The results of ``runs`` in their order, and (trial, seed, run-info record) of each
    trial's captured interference in trial order (none on synthesised interference).
    ``progress`` gets the frames of each batch when it is done; ``batch``: runs a worker
    steps together (as in this process)."""
    inter, infos = _capture_job(interference)
    with connect(spec) as cluster:
        size = spec.runs_per_task or math.ceil(len(runs) / (TASKS_PER_THREAD * cluster.threads))
        parts = batches(runs, max(1, size))
        common = {"environment": environment(), "scenario": scenario, "interference": inter}
        common["batch"] = batch
        tasks = [(common | {"runs": b, "capture_infos": infos},) for b in parts]
        frames = scenario.run.frames
        done = cluster.map(
            simulate_task,
            tasks,
            name="simulate",
            progress=None if progress is None else lambda i: progress(len(parts[i]) * frames),
        )
    records: dict[int, tuple[int, dict[str, Any]]] = {}
    for _, per_trial in done:
        records.update(per_trial)  # a trial cut over two batches gives the same record twice
    results = [r for rs, _ in done for r in rs]
    return results, [(t, seed, md) for t, (seed, md) in sorted(records.items())]


class RecipeCluster:
    """A report recipe's jobs on the cluster (the interface of the recipe's local runner):
    ``trials`` records or reuses and replays, ``sims`` runs in-process jobs."""

    def __init__(self, cluster: Cluster, rec_dir: Path, opened: OpenedCaptures | None, quiet: bool):
        self.cluster, self.quiet = cluster, quiet
        self.rec_dir = rec_dir.resolve()
        inter, infos = _capture_job(opened)
        self.common = {"environment": environment(), "capture_infos": infos}
        self.interference = inter
        self.token = uuid.uuid4().hex

    def _jobs(self, jobs: list[dict[str, Any]]) -> list[dict[str, Any]]:
        out = []
        for job in jobs:
            job = job | self.common
            if job.get("interference") is not None:
                job["interference"] = self.interference
            if "recording" in job:
                job["recording"] = str(self.rec_dir / Path(job["recording"]).name)
            out.append(job)
        return out

    def _map(self, fn, jobs: list, desc: str, **kwargs) -> list:
        from tqdm import tqdm

        with tqdm(total=len(jobs), unit="job", disable=self.quiet, desc=desc, leave=False) as bar:
            return self.cluster.map(fn, jobs, name=desc.replace(" ", "-"),
                                    progress=lambda i: bar.update(1), **kwargs)  # fmt: skip

    def trials(self, jobs: list[dict[str, Any]], desc: str) -> list[tuple[list, bool]]:
        """Each trial job's results and whether its recording was made now."""
        jobs = self._jobs(jobs)
        if not self.cluster.spec.ship_recordings:
            args = [(j | {"share_token": self.token},) for j in jobs]
            return self._map(shared_trial_task, args, desc)

        def prepare(i: int, a: tuple) -> tuple:
            path = Path(a[0]["recording"])
            return a[0], path.read_bytes() if path.exists() else None

        def keep(i: int, result: tuple[list, bytes | None]) -> tuple[list, bool]:
            from crn_hil.files import write_atomic

            results, data = result
            if data is not None:
                write_atomic(jobs[i]["recording"], data)
            return results, data is not None

        # A recording travels inside its task, not scattered to one worker: the scheduler
        # keeps it, so the task can run again when its worker dies. At most two tasks a
        # thread are out at a time, which bounds the recordings held in memory.
        with dask.config.set({"distributed.admin.large-graph-warning-threshold": "8GiB"}):
            return self._map(shipped_trial_task, [(j,) for j in jobs], desc, prepare=prepare,
                             keep=keep, in_flight=2 * self.cluster.threads)  # fmt: skip

    def sims(self, jobs: list[dict[str, Any]], desc: str) -> list[list]:
        return self._map(sim_task, [(j,) for j in self._jobs(jobs)], desc)


@contextlib.contextmanager
def recipe_cluster(
    spec: ClusterSpec, rec_dir: Path, opened: OpenedCaptures | None, quiet: bool
) -> Iterator[RecipeCluster]:
    """A connected ``RecipeCluster``; on a shared path its mark is in ``rec_dir`` meanwhile."""
    with connect(spec) as cluster:
        rec_dir.mkdir(parents=True, exist_ok=True)
        runner = RecipeCluster(cluster, rec_dir, opened, quiet)
        mark = runner.rec_dir / SHARE_MARK.format(token=runner.token)
        if not spec.ship_recordings:
            mark.write_text("crn-hil: a study on a Dask cluster uses this directory\n")
        try:
            yield runner
        finally:
            mark.unlink(missing_ok=True)
