"""What a Dask worker runs for a study, and how a study is sent to a cluster.

The tasks are top-level functions of plain data: a worker unpickles them by name and
imports no Dask of its own for them (the client side, ``crn_hil.app.cluster``, is the one
module that imports Dask). Each task is a list of independent runs and returns their
results in its order:

* ``simulate_task``: a batch of :class:`~crn_hil.run.simulation.RunSpec` of one scenario
  (``simulate --study/--scheduler``), through ``run_batch`` as a local study;
* ``shared_trial_task`` / ``shipped_trial_task``: one trial of a report recipe (record or
  reuse its recording, replay every policy on it), the recording on a shared path or
  shipped as bytes;
* ``sim_task``: a report recipe's in-process runs (long run, no-ordering study).

Every task first checks that the worker would give the client's bytes: the same crn-hil
code (a digest of its sources) and the same numerical libraries. Files are checked where
they are read: a recordings directory on a shared path must hold the client's mark file,
a SigMF capture (always read by path) must be the client's file (its SigMF metadata, its
size and its recorded SHA-512).
"""

from __future__ import annotations

import functools
import hashlib
import socket
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import TYPE_CHECKING, Any

import crn_hil
from crn_hil.errors import CaptureError, SchedulerError

if TYPE_CHECKING:
    pass

#: what must be equal on the client and every worker for the same bytes
_LIBRARIES = ("numpy", "scipy", "filterpy")
#: a shared recordings directory holds this file (with the study's token) while it runs
SHARE_MARK = ".crn-hil-shared-{token}"


@dataclass(frozen=True)
class ClusterSpec:
    """Where and how a study runs on Dask: the scheduler's ``address`` (``tcp://host:port``),
    how long to wait for it and its first worker (``timeout_s``), whether a report's
    recordings travel as bytes (``ship_recordings``) instead of by a shared path, and how
    many runs go into one task of ``simulate`` (``runs_per_task``; None: automatic)."""

    address: str
    timeout_s: float = 10.0
    ship_recordings: bool = False
    runs_per_task: int | None = None
    note: Callable[[str], None] | None = field(default=None, compare=False)


@functools.cache
def environment() -> dict[str, str]:
    """This process's crn-hil version, a digest of its source files, and the versions of
    the numerical libraries its results depend on."""
    root = Path(crn_hil.__file__).parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    env = {"crn-hil": crn_hil.__version__, "crn-hil sources": digest.hexdigest()[:16]}
    return env | {lib: version(lib) for lib in _LIBRARIES}


def check_environment(expected: dict[str, str]) -> None:
    """Refuse to run on a worker whose code or libraries differ from the client's."""
    here = environment()
    for key, want in expected.items():
        if here.get(key) != want:
            raise SchedulerError(
                f"worker {socket.gethostname()} has {key} {here.get(key)}, the client {want}: "
                "install the same crn-hil and numpy/scipy/filterpy on every worker and restart "
                "the workers (a study on a cluster must give the local bytes)"
            )


def _opened_captures(d: dict[str, Any] | None, infos: list[dict[str, Any]] | None, scenario):
    """The capture spec ``d`` opened on this worker (its hashes were checked by the client)
    and checked to be the client's files (``infos``: the client's ``CaptureFile.info``)."""
    if d is None:
        return None
    from crn_hil.app.interference import open_interference
    from crn_hil.rf.capture_spec import CaptureSpec

    spec = CaptureSpec.from_dict(d)
    host = socket.gethostname()
    fix = "captures are read by path: put them at the same path on every machine"
    for p in spec.paths:
        if not Path(p).exists():
            raise CaptureError(f"capture {p} is not on worker {host}; {fix}")
    opened = open_interference(spec, scenario, hashes_checked=True)
    if infos is not None and [f.info for f in opened.files] != infos:
        raise CaptureError(
            f"the capture {spec.paths[0]} on worker {host} is not the client's; {fix}"
        )
    return opened


def simulate_task(task: dict[str, Any]) -> tuple[list, dict[int, tuple[int, dict[str, Any]]]]:
    """Run ``task["runs"]`` (RunSpec) of ``task["scenario"]``; the results in order, and for
    captured interference each trial's (seed, run-info record)."""
    from crn_hil.app.interference import run_on_captures

    check_environment(task["environment"])
    scenario = task["scenario"]
    opened = _opened_captures(task["interference"], task["capture_infos"], scenario)
    results, records = run_on_captures(scenario, task["runs"], opened, batch=task.get("batch"))
    return results, {t: (seed, md) for t, seed, md in records}


def _checked_job(job: dict[str, Any]) -> None:
    from crn_hil.scenario import scenario_from_dict

    check_environment(job["environment"])
    if job.get("interference") is not None:
        scenario = scenario_from_dict(job["scenario"])
        _opened_captures(job["interference"], job["capture_infos"], scenario)


def shared_trial_task(job: dict[str, Any]) -> tuple[list, bool]:
    """A recipe trial whose recording is on a shared path (``job["recording"]``, absolute):
    the client's mark must be in its directory, or the path is not shared."""
    from crn_hil.app.recipe_jobs import trial_job

    _checked_job(job)
    directory = Path(job["recording"]).parent
    if not (directory / SHARE_MARK.format(token=job["share_token"])).exists():
        raise SchedulerError(
            f"the recordings directory {directory} is not shared with worker "
            f"{socket.gethostname()} (the client's mark file is not there): put it on a "
            "filesystem every machine mounts at the same path, or pass --ship-recordings"
        )
    return trial_job(job)


def shipped_trial_task(job: dict[str, Any], data: bytes | None) -> tuple[list, bytes | None]:
    """A recipe trial whose recording travels as bytes: ``data`` (the client's recording,
    None: none yet) is written to a private directory and replayed; a recording made here
    is returned as bytes for the client to keep."""
    from crn_hil.app.recipe_jobs import trial_job

    _checked_job(job)
    with tempfile.TemporaryDirectory(prefix="crn-hil-") as tmp:
        path = Path(tmp) / Path(job["recording"]).name
        if data is not None:
            path.write_bytes(data)
        results, recorded = trial_job(job | {"recording": str(path)})
        return results, path.read_bytes() if recorded else None


def sim_task(job: dict[str, Any]) -> list:
    """A recipe's in-process runs (``crn_hil.app.recipe_jobs.sim_job``) after the checks."""
    from crn_hil.app.recipe_jobs import sim_job

    _checked_job(job)
    return sim_job(job)
