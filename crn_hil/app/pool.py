"""Independent jobs on local worker processes: ``pool_map`` and what the jobs see of it.

``pool_map(fn, jobs, workers, progress)`` is ``[fn(job, progress) for job in jobs]``, on
``workers`` processes when above 1: the results come back by index, never in completion
order, so they do not depend on which worker finished first. In a worker, ``fn`` gets a
progress callable that sends its counts to this process in batches of ``PROGRESS_EVERY``
(the bar still moves every few frames; a frame costs no message); between batches it
checks the pool's stop flag, so when a job fails (or this process is interrupted) the
other jobs stop within a few frames and unwind through their ``with`` blocks (a replay's
``.part`` files are deleted). A job that publishes files calls ``commit_gate()`` just
before: it returns once every job of the map has got that far, so a failed command
publishes nothing (as one process would); such a map may have no more jobs than
workers. Ctrl-C (SIGINT to the process group) interrupts the running jobs where they are,
and this process stops the pool and raises ``KeyboardInterrupt`` as one process would; a
SIGINT to this process alone stops the jobs at their next progress batch.

``split`` cuts a list of runs into contiguous groups by a rule of its length and the
number of groups alone; ``worker_count`` is the ``--workers`` rule.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from tqdm import tqdm

from crn_hil.errors import CrnHilError

PROGRESS_EVERY = 16  # frames a worker counts before it sends them (and checks the stop flag)
_POLL_S = 0.05  # how often this process looks at the jobs while it waits for progress


class Stopped(Exception):  # noqa: N818 - not an error of its own: another job's failure
    """Raised in a worker's job when the pool was told to stop (another job failed)."""


class _Bar(tqdm):
    """A tqdm bar without its monitor thread (this process forks its workers while the
    bar is open: nothing else may be running then; and tqdm never stops the monitor a
    disabled bar starts)."""

    monitor_interval = 0


def progress_bar(total: int, unit: str, desc: str, quiet: bool) -> tqdm:
    """The commands' progress bar (``leave=False``; ``quiet``: none)."""
    return _Bar(total=total, unit=unit, disable=quiet, desc=desc, leave=False)


def local_cpus() -> int:
    """The CPUs this process may run on."""
    return len(os.sched_getaffinity(0))


def worker_count(workers: int | None, jobs: int) -> int:
    """``--workers``: None or 0 = the CPUs this process may use; never more than ``jobs``
    (at least 1)."""
    return max(1, min(workers or local_cpus(), jobs))


def split(items: Sequence, parts: int) -> list[list]:
    """``items`` cut into ``parts`` contiguous groups (fewer if there are fewer items),
    their sizes differing by at most one, the larger first."""
    parts = max(1, min(parts, len(items)))
    size, extra = divmod(len(items), parts)
    out, at = [], 0
    for i in range(parts):
        n = size + (i < extra)
        out.append(list(items[at : at + n]))
        at += n
    return out


# -- in a worker ----------------------------------------------------------------------------
_link: tuple[Any, Any, Any] | None = None  # (progress queue, stop, commit) in a worker
_parent = 0  # the pid of this worker's parent (a changed ppid: the parent has died)


def _init_worker(link: tuple[Any, Any, Any]) -> None:
    global _link, _parent
    signal.signal(signal.SIGINT, _interrupted)
    _link, _parent = link, os.getppid()


def _check_stop() -> None:
    """Raise ``Stopped`` if the pool is stopping or this worker's parent has died (a
    SIGKILLed or SIGTERMed command: nobody would ever open the gate or read a result)."""
    if _link[1].is_set() or os.getppid() != _parent:
        raise Stopped("stopped: another job failed or the command was interrupted")


def _interrupted(signum, frame) -> None:
    """SIGINT in a worker (Ctrl-C reaches the whole process group): a running job stops
    at once (its ``with`` blocks delete its ``.part`` files); an idle worker ignores it
    and leaves to its parent, which stops the pool."""
    if _ticker is not None:
        raise KeyboardInterrupt


class _Ticker:
    """A job's progress in a worker: counts sent to the parent every ``PROGRESS_EVERY``."""

    def __init__(self, index: int):
        self.index, self.count = index, 0

    def __call__(self, n: int) -> None:
        self.count += n
        if self.count >= PROGRESS_EVERY:
            self.flush()

    def flush(self) -> None:
        q = _link[0]
        _check_stop()
        if self.count:
            q.put(("frames", self.index, self.count))
            self.count = 0


_ticker: _Ticker | None = None  # the running job's, in a worker


def _call(fn: Callable, job: Any, index: int) -> Any:
    """``fn(job, progress)`` in a worker (its counts go to this map's ``progress``, if any:
    they also check the stop flag)."""
    global _ticker
    _ticker = _Ticker(index)
    try:
        out = fn(job, _ticker)
        _ticker.flush()
        return out
    finally:
        _ticker = None


def commit_gate() -> None:
    """Wait until every job of the map is ready to publish (or finished); raises
    ``Stopped`` if the map is stopping instead. Returns at once outside a worker."""
    if _ticker is None:
        return
    _ticker.flush()
    q, _, commit = _link
    q.put(("ready", _ticker.index, 0))
    while not commit.wait(_POLL_S):
        _check_stop()


# -- in this process ------------------------------------------------------------------------
def _context() -> multiprocessing.context.BaseContext:
    """How workers start: forked. A forked worker starts in milliseconds with every module
    this process imported (a spawned one or a fork server's first child re-imports numpy,
    scipy and crn_hil: about 0.6 s; benchmarks/bench_batch.py). Forking is safe here: the
    commands that use the pool have no other Python thread when they fork (their bars run
    without tqdm's monitor), never import zenoh (whose runtime threads a fork would
    break), and OpenBLAS quiets its idle pool around a fork itself. Any other thread
    alive, or zenoh loaded: spawned workers."""
    if threading.active_count() == 1 and "zenoh" not in sys.modules:
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context("spawn")


def pool_map(
    fn: Callable[[Any, Callable[[int], None] | None], Any],
    jobs: Sequence[Any],
    workers: int,
    progress: Callable[[int], None] | None = None,
    done: Callable[[int], None] | None = None,
) -> list:
    """``[fn(job, progress) for job in jobs]``, on ``min(workers, len(jobs))`` processes
    when above 1. ``fn`` (a top-level function: it is pickled) and the jobs must be plain
    data; ``fn`` should pass its progress on (in a worker, the stop flag is checked there).
    ``done`` gets 1 per finished job, in job order. A job's exception is raised here
    (the first job's in job order, if several failed) after every worker has stopped."""
    if workers <= 1 or len(jobs) <= 1:
        out = []
        for job in jobs:
            out.append(fn(job, progress))
            if done is not None:
                done(1)
        return out
    ctx = _context()
    link = (ctx.Queue(), ctx.Event(), ctx.Event())
    with ProcessPoolExecutor(
        min(workers, len(jobs)), mp_context=ctx, initializer=_init_worker, initargs=(link,)
    ) as ex:
        futures = [ex.submit(_call, fn, j, i) for i, j in enumerate(jobs)]
        try:
            failed = _watch(futures, link, progress, done)
        except BaseException:  # Ctrl-C: the running jobs end at their next progress batch
            _stop(futures, link)
            raise
    _drain(link[0], progress)  # the workers have exited: their last counts are in
    if failed:
        raise _first_error(futures)
    return [f.result() for f in futures]


def _stop(futures: list[Future], link) -> None:
    """Tell the running jobs to stop; drop the ones not started."""
    link[1].set()
    for f in futures:
        f.cancel()


def _watch(futures: list[Future], link, progress, done) -> bool:
    """Pass the workers' progress on until every job is done (False) or one failed (True:
    the others are told to stop); open the commit gate when every job is ready or done."""
    q, _, commit = link
    ready: set[int] = set()
    finished = 0
    while finished < len(futures):
        try:
            kind, index, n = q.get(timeout=_POLL_S)
        except queue.Empty:
            pass
        else:
            if kind == "frames" and progress is not None:
                progress(n)
            elif kind == "ready":
                ready.add(index)
        if any(f.done() and f.exception() is not None for f in futures):
            _stop(futures, link)
            return True
        while finished < len(futures) and futures[finished].done():
            finished += 1
            if done is not None:
                done(1)
        # a job counts as done for the gate only if it succeeded: one that failed since the
        # check above must not open it
        finished_ok = [f.done() and f.exception() is None for f in futures]
        if not commit.is_set() and all(i in ready or ok for i, ok in enumerate(finished_ok)):
            commit.set()
    return any(f.exception() is not None for f in futures)


def _drain(q, progress) -> None:
    """The counts still in the queue."""
    while True:
        try:
            kind, _, n = q.get_nowait()
        except queue.Empty:
            return
        if kind == "frames" and progress is not None:
            progress(n)


def _first_error(futures: list[Future]) -> BaseException:
    """The exception of the first job that failed in its own right (not stopped by
    another), or why the pool broke (every job has ended)."""
    errors = []
    for f in futures:
        exc = None if f.cancelled() else f.exception()
        if exc is not None and not isinstance(exc, Stopped):
            errors.append(exc)
    real = [e for e in errors if not isinstance(e, BrokenProcessPool)]
    if real:
        return real[0]
    if errors:
        return CrnHilError(
            "a worker process ended abruptly (killed, or out of memory?); run again, with "
            "fewer --workers or --batch"
        )
    return Stopped("stopped")
