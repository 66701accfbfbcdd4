"""The batched lockstep engine: every run of a batch gives what it gives alone, bit for bit
(per-frame metrics, run-level values and every message of every frame)."""

import hashlib
import multiprocessing
import os
import sys
import threading

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from crn_hil.app import pool
from crn_hil.io.log import codec
from crn_hil.policies import policy_ids
from crn_hil.rf.geometry import make_geometry
from crn_hil.rf.interference import SynthesizedInterference
from crn_hil.run.engine import RunInputs, batches, run_batch, run_trial

POLICIES = policy_ids()


class Digest:
    """Observer hashing the encoded bytes of every message of every frame."""

    def __init__(self):
        self.h = hashlib.sha256()

    def on_frame(self, rec):
        msgs = [*rec.inbox, *rec.emulated.blocks, *rec.estimates, rec.state]
        for msg in msgs:
            self.h.update(codec.encode(msg))
        self.h.update(repr(rec.commands).encode())
        self.h.update(repr(sorted(rec.metrics.items())).encode())

    def hexdigest(self):
        return self.h.hexdigest()


def _fingerprint(result, digest):
    """Everything a run produced, exactly (repr keeps every bit of a float)."""
    return (result.policy, result.trial, result.seed, repr(result.params),
            repr(result.per_frame), repr(result.extras), digest.hexdigest())  # fmt: skip


def _alone(inputs):
    d = Digest()
    r = inputs
    res = run_trial(r.scenario, r.policy_id, r.seed, r.trial, r.params, r.source, d,
                    geometry=r.geometry)  # fmt: skip
    return _fingerprint(res, d)


def _batched(inputs, batch=None):
    digests = [Digest() for _ in inputs]
    runs = [
        RunInputs(r.scenario, r.policy_id, r.seed, r.trial, r.params, r.source, r.geometry, d)
        for r, d in zip(inputs, digests, strict=True)
    ]
    results = run_batch(runs, batch=batch)
    return [_fingerprint(res, d) for res, d in zip(results, digests, strict=True)]


def test_every_policy_in_one_batch_is_the_run_alone(quick):
    s = quick.with_frames(30)
    runs = [RunInputs(s, pid, 4, trial=1) for pid in POLICIES]
    runs.append(RunInputs(s, "h-etp", 4, trial=1, params={"feedback_period": 3}))
    got = _batched(runs)
    assert got == [_alone(r) for r in runs]
    assert len({g[-1] for g in got}) == len(runs)  # the runs did differ from each other


def test_trials_frames_and_a_shared_source_mixed(quick):
    """Runs of different trials, lengths and scenarios in one batch, two of them on one
    source object (as a replay's tape), cut into batches of 2."""
    short, long = quick.with_frames(7), quick.with_frames(12)
    geo = make_geometry(long, 9)
    shared = SynthesizedInterference(long, 9, geo)
    runs = [
        RunInputs(long, "c-etp", 9, source=shared, geometry=geo),
        RunInputs(short, "random", 2, trial=2),
        RunInputs(long, "oracle", 9, source=shared, geometry=geo),
        RunInputs(long, "mc", 5, trial=5),
        RunInputs(short, "etp", 2, trial=2),
    ]
    alone = [_alone(r) for r in runs]
    assert _batched(runs) == alone
    assert _batched(runs, batch=2) == alone


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow],
          derandomize=True)  # fmt: skip
@given(
    st.lists(
        st.tuples(st.sampled_from(POLICIES), st.integers(0, 30), st.booleans()),
        min_size=2,
        max_size=5,
    )
)
def test_batch_of_k_equals_batches_of_one(quick, picks):
    s = quick.with_frames(5)
    runs = [
        RunInputs(s, pid, seed, trial=seed, params={"feedback_period": 2} if var and pid == "h-etp"
                  else None)
        for pid, seed, var in picks
    ]  # fmt: skip
    assert _batched(runs) == _batched(runs, batch=1)


def test_batches_keep_within_the_memory_bound(quick):
    import dataclasses

    from crn_hil.rf.emulator import FrameCache

    shared = FrameCache()
    runs = [(RunInputs(quick, "random", 1), shared) for _ in range(50)]
    assert [len(b) for b in batches(runs)] == [50]
    assert [len(b) for b in batches(runs, batch=20)] == [20, 20, 10]
    assert [len(b) for b in batches(runs, memory_bytes=1)] == [1] * 50
    # the paper's full cube (512 pulses, 2048 samples): one run at a time in 512 MiB
    big = dataclasses.replace(quick, radar=dataclasses.replace(
        quick.radar, frame_pulses=512, dwell_pulses=512, gate_samples=2048))  # fmt: skip
    own = [(RunInputs(big, "random", s), FrameCache()) for s in range(3)]
    assert [len(b) for b in batches(own)] == [1, 1, 1]


def test_empty_batch():
    assert run_batch([]) == []


def test_replay_all_batched_writes_the_files_of_one_at_a_time(tmp_path):
    """``replay --policy all --out`` (one file per policy, named REPLAY-<policy>.mcap):
    batched and with ``--batch 1``, the same bytes in every file and the same summary."""
    from click.testing import CliRunner

    from crn_hil.cli.main import cli

    rec = tmp_path / "rec.mcap"
    run = CliRunner().invoke
    res = run(cli, ["record", "--inproc", "--scenario", "quick", "--frames", "12", "--seed",
                    "2", "--out", str(rec), "--quiet"])  # fmt: skip
    assert res.exit_code == 0, res.output
    outs = {}
    for name, extra in (("batched", []), ("one", ["--batch", "1"])):
        d = tmp_path / name
        d.mkdir()
        res = run(cli, ["replay", str(rec), "--policy", "all", "--out", str(d / "r.mcap"),
                        "--summary-json", str(d / "s.json"), "--quiet", *extra])  # fmt: skip
        assert res.exit_code == 0, res.output
        outs[name] = {p.name: p.read_bytes() for p in d.iterdir()}
    assert sorted(outs["batched"]) == sorted([f"r-{p}.mcap" for p in POLICIES] + ["s.json"])
    assert outs["batched"] == outs["one"]


def test_recipe_batched_equals_one_run_at_a_time(tmp_path):
    """A report recipe's summaries: recorded with the runs beside the recording in one
    batch, recorded one run at a time, and replayed from the recordings one at a time."""
    from crn_hil.app.recipe import run_recipe
    from crn_hil.study.report_recipe import load_recipe

    text = (
        'scenario = "quick"\npolicies = ["oracle", "h-etp", "mc"]\ntrials = 2\nseed = 1\n'
        'frames = 8\nrecord_policy = "h-etp"\nworkers = 1\nrecordings = "{}"\n'
        "[tradeoff]\nvalues = [1, 3]\ntrials = 1\n"
        '[no_ordering]\npolicies = ["etp", "c-etp"]\ntrials = 1\n'
    )
    docs = []
    for i, (recs, batch) in enumerate([("a", None), ("b", 1), ("a", 1)]):
        recipe = tmp_path / f"study-{i}.toml"
        recipe.write_text(text.format(recs))
        ran = run_recipe(load_recipe(recipe), tmp_path / f"out-{i}", True, 1, batch=batch)
        assert ran.recorded == (0 if i == 2 else 2)
        # every key but the study's (it names the recipe file)
        docs.append([{k: v for k, v in doc.items() if k != "study"} for _, doc in ran.docs])
    assert len(docs[0]) == 3
    assert docs[0] == docs[1] == docs[2]


def test_replay_on_two_workers_writes_the_bytes_of_one(tmp_path):
    """``replay --policy all --out --workers 2`` (the policies cut 4 + 3 over two forked
    workers, each writing its own files): every file and the summary are the bytes of
    ``--workers 1``."""
    from click.testing import CliRunner

    from crn_hil.cli.main import cli

    rec = tmp_path / "rec.mcap"
    run = CliRunner().invoke
    res = run(cli, ["record", "--inproc", "--scenario", "quick", "--frames", "40", "--seed",
                    "4", "--out", str(rec), "--quiet"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert threading.active_count() == 1  # so the workers are forked (``pool._context``)
    outs = {}
    for workers in ("1", "2"):
        d = tmp_path / f"w{workers}"
        d.mkdir()
        res = run(cli, ["replay", str(rec), "--policy", "all", "--out", str(d / "r.mcap"),
                        "--summary-json", str(d / "s.json"), "--workers", workers,
                        "--quiet"])  # fmt: skip
        assert res.exit_code == 0, res.output
        outs[workers] = {p.name: p.read_bytes() for p in d.iterdir()}
    assert sorted(outs["1"]) == sorted([f"r-{p}.mcap" for p in POLICIES] + ["s.json"])
    assert outs["1"] == outs["2"]


def test_simulate_on_two_workers_gives_the_summary_of_one(tmp_path):
    """Three policies x three trials on two workers (5 + 4 runs: trial 1 is cut between
    them): the summary JSON is the bytes of ``--workers 1``."""
    from click.testing import CliRunner

    from crn_hil.cli.main import cli

    docs = []
    for workers in ("1", "2"):
        out = tmp_path / f"s{workers}.json"
        res = CliRunner().invoke(cli, ["simulate", "--scenario", "quick", "--frames", "12",
                                       "--policy", "oracle", "--policy", "h-etp", "--policy",
                                       "mc", "--trials", "3", "--seed", "7", "--workers",
                                       workers, "--summary-json", str(out), "--quiet"])  # fmt: skip
        assert res.exit_code == 0, res.output
        docs.append(out.read_bytes())
    assert docs[0] == docs[1]


def test_spawned_workers_when_a_thread_is_running(quick):
    """With another thread alive (or zenoh imported) the pool does not fork
    (``pool._context``): spawned workers, the same results."""
    from crn_hil.app.interference import run_on_workers
    from crn_hil.app.pool import _context
    from crn_hil.run.simulation import study_runs

    s = quick.with_frames(6)
    runs = study_runs(["oracle", "mc"], 1, 3)
    alone, _ = run_on_workers(s, runs, None, workers=1)
    release = threading.Event()
    thread = threading.Thread(target=release.wait)
    thread.start()
    try:
        assert _context().get_start_method() == "spawn"
        spread, _ = run_on_workers(s, runs, None, workers=2)
    finally:
        release.set()
        thread.join()
    loaded = "zenoh" in sys.modules  # another test of the session may have imported it
    assert _context().get_start_method() == ("spawn" if loaded else "fork")

    def key(r):
        return (r.policy, r.trial, r.seed, repr(r.params), repr(r.per_frame), repr(r.extras))

    assert [key(r) for r in spread] == [key(r) for r in alone]


def test_split_is_contiguous_and_balanced():
    from crn_hil.app.pool import split, worker_count

    assert split(list(range(7)), 2) == [[0, 1, 2, 3], [4, 5, 6]]
    assert split(list(range(3)), 5) == [[0], [1], [2]]
    assert split(list(range(9)), 3) == [[0, 1, 2], [3, 4, 5], [6, 7, 8]]
    assert worker_count(8, 3) == 3 and worker_count(1, 7) == 1 and worker_count(None, 0) == 1


def test_a_worker_whose_parent_died_stops(monkeypatch):
    """A worker stops at its next progress batch or gate wait once its parent is gone (a
    SIGKILLed command): nobody would open the gate or read its result."""
    link = (None, multiprocessing.get_context("fork").Event(), None)
    monkeypatch.setattr(pool, "_link", link)
    monkeypatch.setattr(pool, "_parent", os.getppid())
    pool._check_stop()  # the parent is alive and nothing asked to stop
    monkeypatch.setattr(pool, "_parent", os.getppid() + 1)  # another parent: ours is gone
    with pytest.raises(pool.Stopped):
        pool._check_stop()
