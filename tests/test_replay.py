"""Replay: faithfulness for every policy, determinism, seeds, prefixes, streaming, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap.writer import Writer

from crn_hil.app.replay import plan_replay, replay_recording, run_plan
from crn_hil.cli.main import cli
from crn_hil.errors import PolicyError, RecordingError, TransportError
from crn_hil.io.log import topics
from crn_hil.io.log.diff import first_difference
from crn_hil.io.log.frame_writer import FrameLogger
from crn_hil.io.log.reader import open_run_log
from crn_hil.io.log.run_info import make_run_info
from crn_hil.io.log.tape import RecordedTape, tape_extent
from crn_hil.io.log.writer import RunLogWriter
from crn_hil.policies import policy_ids, resolve_params
from crn_hil.rf.geometry import make_geometry
from crn_hil.run.engine import run_trial
from crn_hil.scenario_files import load_scenario

FRAMES = 24
SEED = 5


def _cli(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def _one_error_line(res) -> str:
    assert res.exit_code != 0, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), res.output
    return lines[0]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """One in-process recording per registered policy (quick profile, FRAMES frames)."""
    d = tmp_path_factory.mktemp("recordings")
    out = {}
    for pid in policy_ids():
        path = d / f"{pid}.mcap"
        res = _cli("record", "--inproc", "--scenario", "quick", "--frames", FRAMES, "--policy", pid,
                   "--seed", SEED, "--out", path, "--quiet")  # fmt: skip
        assert res.exit_code == 0, res.output
        out[pid] = path
    return out


@pytest.mark.parametrize("policy", policy_ids())
def test_replay_of_recorded_policy_and_seed_reproduces_the_recording(recordings, tmp_path, policy):
    rec = recordings[policy]
    out = tmp_path / "replay.mcap"
    [result] = replay_recording(rec, policy, out=out)
    assert result.seed == SEED and len(result.per_frame["regret"]) == FRAMES
    diff = first_difference(rec, out)
    assert diff is None, diff.describe()
    # the comparison covered every topic: IQ, estimates, state, feedback, tape, truth, metrics
    log = open_run_log(out)
    log.scan()
    assert {topics.iq(0), topics.estimate(0), topics.STATE, topics.TAPE, topics.METRICS} <= set(
        log.topic_stats
    )
    assert log.info.mode == "replay" and log.info.extra["replay_of"]["policy"] == policy


def test_divergence_names_the_first_frame_and_topic(recordings, tmp_path):
    rec = recordings["random"]
    out = tmp_path / "other-seed.mcap"
    replay_recording(rec, "random", seed=SEED + 1, out=out)
    diff = first_difference(rec, out)
    assert diff is not None
    # frame 0's tape and geometry are the recording's; the first receiver noise is not
    assert diff.frame == 0 and diff.topic == topics.iq(0)
    assert "frame 0" in diff.describe() and topics.iq(0) in diff.describe()
    # a shorter log is reported at the frame where it ends
    short = tmp_path / "short.mcap"
    replay_recording(rec, "random", frames=FRAMES - 4, out=short)
    diff = first_difference(rec, short)
    assert diff is not None and diff.frame == FRAMES - 4


def test_seed_override_changes_noise_but_keeps_the_tape_and_geometry(recordings, tmp_path):
    rec = recordings["random"]
    out = tmp_path / "s9.mcap"
    replay_recording(rec, "random", seed=9, out=out)
    assert first_difference(rec, out, [topics.TAPE, topics.GEOMETRY]) is None
    assert first_difference(rec, out, [topics.iq(0)]) is not None
    assert open_run_log(out).info.seed == 9
    # and the replayed geometry is the recording's, not the one seed 9 would draw
    g9 = make_geometry(load_scenario("quick"), 9)
    geo = next(open_run_log(out).decoded([topics.GEOMETRY]))[2]
    assert not (geo.nodes_m == g9.nodes_m).all()


def test_same_replay_twice_gives_identical_bytes(recordings, tmp_path):
    rec = recordings["h-etp"]
    outs = []
    for i in range(2):
        out, summ = tmp_path / f"r{i}.mcap", tmp_path / f"s{i}.json"
        res = _cli("replay", rec, "--policy", "c-etp", "--seed", 11, "--out", out,
                   "--summary-json", summ, "--quiet")  # fmt: skip
        assert res.exit_code == 0, res.output
        assert "c-etp" in res.output and "cum_regret" in res.output
        outs.append((out.read_bytes(), summ.read_bytes()))
    assert outs[0] == outs[1]
    summary = json.loads(outs[0][1])
    assert summary["seed"] == 11 and summary["runs"][0]["policy"] == "c-etp"
    assert summary["replay"]["replay_of"]["run_id"] == open_run_log(rec).info.run_id


def test_summary_matches_simulate_format(recordings, tmp_path):
    rec = recordings["oracle"]
    summ = tmp_path / "s.json"
    sim = tmp_path / "sim.json"
    assert _cli("replay", rec, "--summary-json", summ, "--quiet").exit_code == 0
    res = _cli("simulate", "--scenario", "quick", "--frames", FRAMES, "--policy", "oracle",
               "--seed", SEED, "--summary-json", sim, "--quiet")  # fmt: skip
    assert res.exit_code == 0, res.output
    a, b = json.loads(summ.read_text()), json.loads(sim.read_text())
    assert set(a) - {"replay"} == set(b)
    assert set(a["runs"][0]) == set(b["runs"][0])
    # the recorded run is a simulate run of the same scenario, policy and seed
    assert a["runs"] == b["runs"]


def test_prefix_is_the_start_of_the_full_replay(recordings, tmp_path):
    rec = recordings["c-etc"]
    full, part = tmp_path / "full.mcap", tmp_path / "part.mcap"
    [a] = replay_recording(rec, "etp", seed=2, out=full)
    [b] = replay_recording(rec, "etp", seed=2, frames=10, out=part)
    for key in ("regret", "position_error_m", "channels", "feedback_values"):
        assert b.per_frame[key] == a.per_frame[key][:10]
    diff = first_difference(full, part)
    assert diff is not None and diff.frame == 10


def test_all_policies_with_params_and_one_file_each(recordings, tmp_path):
    rec = recordings["random"]
    out = tmp_path / "all.mcap"
    res = _cli("replay", rec, "--policy", "all", "--frames", 6, "--out", out, "--quiet",
               "--param", "h-etp.feedback_period=3")  # fmt: skip
    assert res.exit_code == 0, res.output
    for pid in policy_ids():
        p = tmp_path / f"all-{pid}.mcap"
        assert p.exists(), pid
        assert any(ln.split()[0] == pid for ln in res.output.splitlines() if ln.strip())
    info = open_run_log(tmp_path / "all-h-etp.mcap").info
    assert info.params["feedback_period"] == 3


def test_recorded_params_are_the_default(tmp_path):
    rec = tmp_path / "p.mcap"
    res = _cli("record", "--inproc", "--scenario", "quick", "--frames", 8, "--policy", "h-etp",
               "--param", "h-etp.feedback_period=4", "--out", rec, "--quiet")  # fmt: skip
    assert res.exit_code == 0, res.output
    out = tmp_path / "r.mcap"
    [r] = replay_recording(rec, "h-etp", out=out)
    assert r.params["feedback_period"] == 4
    assert first_difference(rec, out) is None


def test_tape_is_streamed_two_frames_at_most(recordings):
    rec = recordings["oracle"]  # the oracle looks one frame ahead
    log = open_run_log(rec)
    scenario = log.scenario

    class Watch(RecordedTape):
        peak = 0

        def frame(self, k):
            out = super().frame(k)
            Watch.peak = max(Watch.peak, len(self._kept))
            return out

    geometry = next(log.decoded([topics.GEOMETRY]))[2]
    metrics = []
    for prefetch in (True, False):
        tape = Watch(log, scenario, FRAMES, prefetch=prefetch)
        Watch.peak = 0
        try:
            r = run_trial(scenario, "oracle", SEED, source=tape, geometry=geometry)
        finally:
            tape.close()
        assert tape.read == FRAMES and Watch.peak <= 2  # each frame decoded once, kept briefly
        metrics.append(r.per_frame)
    assert metrics[0] == metrics[1]
    # going back restarts the stream and still gives the recorded frame
    tape = RecordedTape(log, scenario, FRAMES)
    try:
        a = tape.frame(5).iq.copy()
        assert (tape.frame(0).iq != a).any() and (tape.frame(5).iq == a).all()
    finally:
        tape.close()


def test_tape_reader_process_is_stopped_and_its_death_is_a_clear_error(recordings):
    """The tape is read and decompressed in a child process: closing the tape stops it, and
    a reader that dies mid-run is an error naming the file, not a hang or a short tape."""
    log = open_run_log(recordings["random"])
    tape = RecordedTape(log, log.scenario, FRAMES)
    try:
        assert tape.frame(0).frame == 0
        proc = tape._stream._proc
        assert proc.poll() is None
        proc.kill()
        proc.wait()
        with pytest.raises(RecordingError, match="tape reader process stopped"):
            for k in range(1, FRAMES):
                tape.frame(k)
    finally:
        tape.close()
    tape = RecordedTape(log, log.scenario, FRAMES)
    tape.frame(3)
    proc = tape._stream._proc
    tape.close()  # a prefix: the reader is stopped, not left running
    assert proc.poll() is not None


# -- bad input ------------------------------------------------------------------------------
def test_not_a_recording(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("hello")
    assert "not an MCAP" in _one_error_line(_cli("replay", text, "--policy", "random"))
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    line = _one_error_line(_cli("replay", foreign, "--policy", "random"))
    assert "crn-hil.run" in line and "not written by crn-hil" in line
    assert "does not exist" in _one_error_line(_cli("replay", tmp_path / "nope.mcap"))


def test_truncated_recording_replays_its_intact_frames(tmp_path):
    rec = tmp_path / "long.mcap"
    res = _cli("record", "--inproc", "--scenario", "quick", "--frames", 30, "--policy", "random",
               "--seed", 1, "--chunk-size", 32768, "--no-views", "--out", rec,
               "--quiet")  # fmt: skip
    assert res.exit_code == 0, res.output
    cut = tmp_path / "cut.mcap"
    data = rec.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    extent = tape_extent(open_run_log(cut))
    assert not extent.complete and 0 < extent.frames < 30
    out = tmp_path / "r.mcap"
    res = CliRunner().invoke(
        cli, ["replay", str(cut), "--out", str(out), "--quiet"], catch_exceptions=False
    )
    assert res.exit_code == 0, res.output
    assert "truncated" in res.output and f"{extent.frames} intact tape frames" in res.output
    # what it replays is exactly the start of the complete recording
    diff = first_difference(rec, out)
    assert diff is not None and diff.frame == extent.frames
    line = _one_error_line(_cli("replay", cut, "--frames", extent.frames + 1))
    assert "truncated" in line and f"only {extent.frames} tape frames" in line


class _DropTape:
    """RunLogWriter proxy that leaves out the tape (a recording without a tape)."""

    def __init__(self, w):
        self.w = w

    def write_message(self, topic, t, msg):
        if topic != topics.TAPE:
            self.w.write_message(topic, t, msg)

    def write(self, topic, t, data):
        self.w.write(topic, t, data)

    def add_metadata(self, name, data, **kwargs):
        self.w.add_metadata(name, data, **kwargs)


def test_recording_without_a_tape(tmp_path):
    scenario = load_scenario("quick").with_frames(3)
    path = tmp_path / "notape.mcap"
    with RunLogWriter(path) as w:
        w.start(make_run_info(scenario, 0, "random", resolve_params("random", None)))
        logger = FrameLogger(_DropTape(w), scenario, make_geometry(scenario, 0))
        run_trial(scenario, "random", 0, observer=logger)
    line = _one_error_line(_cli("replay", path, "--policy", "random"))
    assert "no interference tape" in line


def test_unknown_policy_frames_beyond_and_nothing_overwritten(recordings, tmp_path):
    rec = recordings["random"]
    out = tmp_path / "keep.mcap"
    out.write_bytes(b"precious")
    before = rec.read_bytes()
    line = _one_error_line(_cli("replay", rec, "--policy", "nope", "--out", tmp_path / "x.mcap"))
    assert "unknown policy 'nope'" in line
    line = _one_error_line(
        _cli("replay", rec, "--frames", FRAMES + 1, "--out", tmp_path / "x.mcap")
    )
    assert f"only {FRAMES} tape frames" in line
    assert "already exists" in _one_error_line(_cli("replay", rec, "--out", out))
    assert "the same file" in _one_error_line(_cli("replay", rec, "--out", rec, "--force"))
    line = _one_error_line(_cli("replay", rec, "--param", "h-etp.nope=1", "--policy", "h-etp"))
    assert "no parameter 'nope'" in line
    assert out.read_bytes() == b"precious" and rec.read_bytes() == before
    assert not (tmp_path / "x.mcap").exists()
    with pytest.raises(PolicyError):
        plan_replay(rec, [])
    with pytest.raises(TransportError):
        plan_replay(rec, "random", bus="udp")
    with pytest.raises(RecordingError):
        run_plan(plan_replay(rec, "random", frames=FRAMES + 5))


def test_out_with_force_overwrites(recordings, tmp_path):
    out = tmp_path / "o.mcap"
    out.write_bytes(b"old")
    res = _cli("replay", recordings["random"], "--frames", 3, "--out", out, "--force", "--quiet")
    assert res.exit_code == 0, res.output
    assert open_run_log(out).scan().complete
    assert Path(out).stat().st_size > 3


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_other_chunk_compressions_replay_faithfully(tmp_path, compression):
    rec, out = tmp_path / "c.mcap", tmp_path / "r.mcap"
    res = _cli("record", "--scenario", "quick", "--frames", 5, "--policy", "random",
               "--compression", compression, "--out", rec, "--quiet")  # fmt: skip
    assert res.exit_code == 0, res.output
    replay_recording(rec, "random", out=out)
    diff = first_difference(rec, out)
    assert diff is None, diff.describe()


def test_batch_with_the_bus_is_refused(recordings, tmp_path):
    """--batch steps policies together in one process: with --bus zenoh it would do
    nothing, so it is refused before any process starts or any file is written."""
    res = _cli("replay", recordings["random"], "--policy", "all", "--bus", "zenoh", "--batch", 2,
               "--out", tmp_path / "r.mcap")  # fmt: skip
    assert res.exit_code == 2 and "leave out --batch" in _one_error_line(res)
    assert not list(tmp_path.iterdir())


def test_workers_with_the_bus_are_refused(recordings, tmp_path):
    """--workers splits the policies over local processes: with --bus zenoh (a process
    group per policy) it is refused as --batch is."""
    res = _cli("replay", recordings["random"], "--policy", "all", "--bus", "zenoh",
               "--workers", 2, "--out", tmp_path / "r.mcap")  # fmt: skip
    assert res.exit_code == 2 and "leave out --workers" in _one_error_line(res)
    assert not list(tmp_path.iterdir())


def test_a_failing_worker_stops_the_replay_and_publishes_nothing(recordings, tmp_path):
    """The last worker's group (etp, mc, random) cannot write mc's file: the command
    ends with that one error line, the other worker is stopped before publishing any of
    its files, no ``.part`` is left and no worker process is left running."""
    import multiprocessing

    (tmp_path / "r-mc.mcap.part").mkdir()  # where mc's replay would be written
    res = _cli("replay", recordings["random"], "--policy", "all", "--workers", 2,
               "--out", tmp_path / "r.mcap", "--summary-json", tmp_path / "s.json",
               "--quiet")  # fmt: skip
    assert "r-mc.mcap" in _one_error_line(res)
    assert [p.name for p in tmp_path.iterdir()] == ["r-mc.mcap.part"]
    assert multiprocessing.active_children() == []


def test_a_damaged_tape_fails_in_the_workers_with_one_error(recordings, tmp_path):
    """A chunk of the tape changed on disk: found by the workers as they read it (the
    plan reads only the index), one error line, no file written, nothing left running."""
    import multiprocessing

    bad = tmp_path / "bad.mcap"
    data = bytearray(recordings["random"].read_bytes())
    at = int(len(data) * 0.6)
    data[at : at + 64] = bytes(b ^ 0xFF for b in data[at : at + 64])
    bad.write_bytes(bytes(data))
    res = _cli("replay", bad, "--policy", "all", "--workers", 2, "--out", tmp_path / "r.mcap",
               "--quiet")  # fmt: skip
    assert "fails its CRC" in _one_error_line(res)
    assert [p.name for p in tmp_path.iterdir()] == ["bad.mcap"]
    assert multiprocessing.active_children() == []
