"""Studies on a Dask cluster (``--scheduler``): the local bytes, a killed worker, the errors.

Every cluster is a ``LocalCluster`` of worker processes on 127.0.0.1 with the dashboard off;
the studies are tiny (the quick profile, tens of frames)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from click.testing import CliRunner
from test_report import RECIPE, _one_line_error  # RECIPE: quick, 25 frames, 2 trials

from crn_hil.app.cluster_tasks import (
    SHARE_MARK,
    ClusterSpec,
    check_environment,
    environment,
    shared_trial_task,
)
from crn_hil.app.recipe import run_recipe
from crn_hil.app.simulate import plan_study, run_simulation
from crn_hil.cli.main import cli
from crn_hil.errors import SchedulerError
from crn_hil.study.report_recipe import load_recipe

distributed = pytest.importorskip("distributed")
pytestmark = pytest.mark.dask

STUDY = """scenario = "quick"
policies = ["h-etp", "random", "c-etc"]
trials = 2
seed = 5
frames = 20
"""


def _local_cluster(n_workers: int = 2):
    """Worker processes and the scheduler on 127.0.0.1; no dashboard, and the scheduler's
    HTTP endpoint (health, metrics) on a free loopback port instead of 8787."""
    http = {"dashboard": False, "dashboard_address": "127.0.0.1:0"}
    return distributed.LocalCluster(
        n_workers=n_workers, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None, scheduler_kwargs=http,
    )  # fmt: skip


@pytest.fixture(scope="module")
def cluster():
    with _local_cluster() as c:
        yield c


def _run(args: list[str]):
    return CliRunner().invoke(cli, args, catch_exceptions=False)


def test_a_study_on_the_cluster_is_the_local_study_byte_for_byte(cluster, tmp_path):
    study = tmp_path / "s.toml"
    study.write_text(STUDY)
    local = _run(["simulate", "--study", str(study), "--quiet",
                  "--summary-json", str(tmp_path / "local.json")])  # fmt: skip
    assert local.exit_code == 0, local.output
    for per_task in ([], ["--runs-per-task", "4"]):  # 1 (automatic), and across a trial
        out = tmp_path / f"dask{len(per_task)}{per_task[-1:]}.json"
        res = _run(["simulate", "--study", str(study), "--summary-json", str(out),
                    "--scheduler", cluster.scheduler_address, *per_task])  # fmt: skip
        assert res.exit_code == 0, res.output
        assert out.read_bytes() == (tmp_path / "local.json").read_bytes(), per_task
        assert res.stdout.replace(out.name, "local.json") == local.stdout  # the table
        assert "note: runs on the Dask scheduler at tcp://127.0.0.1:" in res.stderr
    runs = json.loads(out.read_text())["runs"]
    assert [(r["trial"], r["policy"]) for r in runs] == [
        (t, p) for t in range(2) for p in ("h-etp", "random", "c-etc")
    ]


def test_the_cluster_listens_on_loopback_only(cluster):
    from proc_scan import descendants, tcp_sockets

    pids = [os.getpid(), *descendants(os.getpid())]  # the scheduler runs in this process
    listening = [s for s in tcp_sockets(pids) if s[2] == "0A"]
    assert len(listening) >= 5  # the scheduler, its HTTP endpoint, 2 nannies, 2 workers
    assert all(local.startswith("0100007F:") for local, _, _ in listening), listening


def _outputs(out: Path) -> dict[str, bytes]:
    """Every file of a report directory; in report.md the lines with wall times (which
    differ between any two runs) are masked."""
    files = {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    files["report.md"] = re.sub(rb".*s wall.*", b"<masked>", files["report.md"])
    return files


def _same_recordings(got: Path, want: Path) -> None:
    """The two directories hold the two trials' recordings, byte for byte, and nothing else
    (no mark file left behind)."""
    names = ["trial-000.mcap", "trial-001.mcap"]
    assert sorted(p.name for p in got.iterdir()) == names
    for name in names:
        assert (got / name).read_bytes() == (want / name).read_bytes(), name


def test_a_report_on_the_cluster_writes_the_local_files(cluster, tmp_path, monkeypatch):
    """The whole report (summaries, tables, figures, recordings) from a shared recordings
    directory; the recipe's runs with the recordings shipped as bytes, made and reused."""
    outputs = {}
    for how in ("local", "shared"):
        (tmp_path / how).mkdir()
        monkeypatch.chdir(tmp_path / how)  # the same relative names in report.md
        Path("study.toml").write_text(RECIPE)
        args = ["report", "study.toml", "--out", "out", "--quiet"]
        res = _run(args if how == "local" else [*args, "--scheduler", cluster.scheduler_address])
        assert res.exit_code == 0, res.output
        assert "2 recorded now, 0 reused" in res.stdout
        outputs[how] = _outputs(Path("out"))
    assert outputs["shared"] == outputs["local"]
    local_recs = tmp_path / "local" / "recs"
    _same_recordings(tmp_path / "shared" / "recs", local_recs)
    assert {"summaries/study-summary.json", "regret.png", "table.csv"} <= outputs["local"].keys()
    monkeypatch.chdir(tmp_path / "local")  # the recipe's path is in the summaries
    shipped = replace(load_recipe("study.toml"), recordings=tmp_path / "shipped")
    spec = ClusterSpec(cluster.scheduler_address, ship_recordings=True)
    for made in (2, 0):  # made on the workers and sent back, then sent to them and reused
        ran = run_recipe(shipped, tmp_path / f"out{made}", True, None, spec)
        assert ran.recorded == made
        for path, _ in ran.docs:
            name = Path(path).name
            assert Path(path).read_bytes() == outputs["local"][f"summaries/{name}"], name
        _same_recordings(shipped.recordings, local_recs)


def test_a_killed_worker_changes_nothing(tmp_path):
    """One worker's process is killed while it runs a task, after the first results are in:
    Dask runs that task again, and the summary is the local one byte for byte."""
    study = tmp_path / "s.toml"
    study.write_text(STUDY.replace("frames = 20", "frames = 60"))  # tasks of ~0.1-0.3 s
    local = tmp_path / "local.json"
    run_simulation(plan_study(study, summary_json=local))
    with _local_cluster() as lc, distributed.Client(lc, set_as_default=False) as client:
        pids = client.run(os.getpid)
        killed: list[tuple[int, list[str]]] = []

        def kill_one_busy_worker(frames: int) -> None:
            busy = [(addr, keys) for addr, keys in client.processing().items() if keys]
            if killed or not busy:  # (not busy: the next result tries again)
                return
            addr, keys = busy[0]
            os.kill(pids[addr], signal.SIGKILL)
            killed.append((pids[addr], list(keys)))

        spec = ClusterSpec(lc.scheduler_address, runs_per_task=1)
        out = tmp_path / "dask.json"
        run_simulation(plan_study(study, summary_json=out), kill_one_busy_worker, spec)
        assert out.read_bytes() == local.read_bytes()
        assert killed, "no worker was busy when a result came in"
        pid, keys = killed[0]
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)  # it is gone (its nanny started a new worker)
        for key in keys:  # started once on the killed worker, and again elsewhere
            story = lc.scheduler.story(key)
            started = [s for s in story if s[2] == "processing"]
            assert len(started) >= 2, story


def test_unreachable_scheduler_bad_address_and_no_worker(tmp_path):
    study = tmp_path / "s.toml"
    study.write_text(STUDY)
    summary = tmp_path / "summary.json"
    base = ["simulate", "--study", str(study), "--quiet", "--summary-json", str(summary)]
    msg = _one_line_error(
        _run([*base, "--scheduler", "tcp://127.0.0.1:9", "--scheduler-timeout", "1"])
    )
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9 within 1 s" in msg
    assert "dask scheduler" in msg
    msg = _one_line_error(_run([*base, "--scheduler", "no-port-here"]))
    assert "not a scheduler address" in msg and "tcp://HOST:PORT" in msg
    with _local_cluster(n_workers=0) as lc:
        args = [*base, "--scheduler", lc.scheduler_address, "--scheduler-timeout", "0.5"]
        msg = _one_line_error(_run(args))
    assert "has no worker after 0.5 s" in msg and "dask worker tcp://127.0.0.1:" in msg
    assert not summary.exists()


def test_options_that_need_a_scheduler_and_a_scheduler_that_is_not_needed(tmp_path):
    study = tmp_path / "s.toml"
    study.write_text(STUDY)
    msg = _one_line_error(_run(["simulate", "--study", str(study), "--runs-per-task", "2"]))
    assert "--runs-per-task goes with --scheduler" in msg
    recipe = tmp_path / "r.toml"
    recipe.write_text(RECIPE)
    msg = _one_line_error(_run(["report", str(recipe), "--out", str(tmp_path / "o"),
                                "--ship-recordings"]))  # fmt: skip
    assert "--ship-recordings goes with --scheduler" in msg
    msg = _one_line_error(_run(["report", str(recipe), "--out", str(tmp_path / "o"),
                                "--scheduler", "tcp://127.0.0.1:9", "--workers", "2"]))  # fmt: skip
    assert "--workers" in msg and "drop it" in msg
    summary = tmp_path / "s.json"
    summary.write_text("{}")
    msg = _one_line_error(_run(["report", str(summary), "--out", str(tmp_path / "o"),
                                "--scheduler", "tcp://127.0.0.1:9"]))  # fmt: skip
    assert "summary JSON files need no runs" in msg
    assert not (tmp_path / "o").exists()


def test_without_dask_the_scheduler_option_says_what_to_install(tmp_path, monkeypatch):
    study = tmp_path / "s.toml"
    study.write_text(STUDY)
    monkeypatch.delitem(sys.modules, "crn_hil.app.cluster", raising=False)
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed fails
    msg = _one_line_error(
        _run(["simulate", "--study", str(study), "--scheduler", "tcp://127.0.0.1:9"])
    )
    assert "pip install 'crn-hil[dask]'" in msg


def test_a_worker_without_the_shared_directory_or_with_other_code_refuses(tmp_path):
    job = {"environment": environment(), "recording": str(tmp_path / "trial-000.mcap"),
           "share_token": "abc", "interference": None}  # fmt: skip
    with pytest.raises(SchedulerError) as err:
        shared_trial_task(job)
    assert f"recordings directory {tmp_path} is not shared" in str(err.value)
    assert "--ship-recordings" in str(err.value)
    assert not (tmp_path / "trial-000.mcap").exists()  # refused before recording anything
    (tmp_path / SHARE_MARK.format(token="abc")).write_text("")
    with pytest.raises(SchedulerError, match="the client 0.0: install the same crn-hil"):
        check_environment(environment() | {"numpy": "0.0"})
    with pytest.raises(SchedulerError, match="crn-hil sources"):
        shared_trial_task(job | {"environment": environment() | {"crn-hil sources": "x"}})
    check_environment(environment())


def test_a_lost_scheduler_is_one_error_line(tmp_path):
    """The scheduler's process is killed mid-study: the study ends with a SchedulerError
    that says so (the command prints it as its one ``error:`` line)."""
    study = tmp_path / "s.toml"
    study.write_text(STUDY.replace("frames = 20", "frames = 60"))
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    loop = ["--host", "127.0.0.1", "--no-dashboard", "--dashboard-address", "127.0.0.1:0"]
    info = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([*dask, "--port", "0", "--scheduler-file", str(info), *loop],
                              stderr=subprocess.DEVNULL)]  # fmt: skip
    try:
        worker = [sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file",
                  str(info), "--nthreads", "1", "--no-nanny", *loop]  # fmt: skip
        procs.append(subprocess.Popen(worker, stderr=subprocess.DEVNULL))
        with distributed.Client(
            scheduler_file=str(info), timeout=30, set_as_default=False
        ) as client:
            client.wait_for_workers(1, timeout=30)
            address = client.scheduler.address

        def kill_scheduler(frames: int) -> None:
            procs[0].kill()

        spec = ClusterSpec(address, runs_per_task=1)
        with pytest.raises(SchedulerError, match=f"lost the Dask scheduler at {address}"):
            run_simulation(plan_study(study), kill_scheduler, spec)
    finally:
        for p in procs:
            p.kill()
            p.wait()
