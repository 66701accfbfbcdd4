"""MCAP recording: codec round trip, message counts, integrity, recovery, bad inputs."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from crn_hil.cli.main import cli
from crn_hil.errors import RecordingError
from crn_hil.files import part_path
from crn_hil.io.log import catalog, codec, topics
from crn_hil.io.log.codec import FrameMetrics
from crn_hil.io.log.frame_writer import FrameLogger
from crn_hil.io.log.reader import open_run_log
from crn_hil.io.log.recover import recover
from crn_hil.io.log.run_info import make_run_info
from crn_hil.io.log.writer import RunLogWriter
from crn_hil.messages import Feedback, IQBlock, NodeEstimate, TrackState
from crn_hil.policies import resolve_params
from crn_hil.rf.emulator import FrameTruth
from crn_hil.rf.geometry import Geometry, make_geometry
from crn_hil.rf.interference import TapeFrame
from crn_hil.run.engine import run_trial
from crn_hil.scenario_files import load_scenario

SEED = 3
POLICY = "random"


class Capture:
    """Observer that keeps every record (to compare with what is read back)."""

    def __init__(self, inner):
        self.inner = inner
        self.records = []

    def on_frame(self, rec):
        self.records.append(rec)
        self.inner.on_frame(rec)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    scenario = load_scenario("quick").with_frames(20)
    path = tmp_path_factory.mktemp("rec") / "quick.mcap"
    geometry = make_geometry(scenario, SEED)
    with RunLogWriter(path, chunk_size=32 * 1024) as w:
        w.start(make_run_info(scenario, SEED, POLICY, resolve_params(POLICY, None)))
        cap = Capture(FrameLogger(w, scenario, geometry))
        run_trial(scenario, POLICY, SEED, observer=cap)
    return scenario, geometry, path, cap.records


def _eq(a, b) -> bool:
    """Exact equality for crn-hil messages (arrays: same dtype, shape and values)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, IQBlock | TapeFrame | FrameTruth | Geometry):
        for name in a.__dataclass_fields__:
            x, y = getattr(a, name), getattr(b, name)
            if isinstance(x, np.ndarray):
                y = np.asarray(y)
                if x.shape != y.shape or x.dtype.kind != y.dtype.kind or not np.array_equal(x, y):
                    return False
            elif x != y:
                return False
        return True
    return a == b


def test_every_message_reads_back_equal(quick_run):
    scenario, geometry, path, records = quick_run
    log = open_run_log(path)
    got: dict[str, list] = {}
    for topic, _, msg in log.decoded():
        got.setdefault(topic, []).append(msg)
    assert _eq(got[topics.GEOMETRY][0], geometry)
    m_nodes = scenario.network.nodes
    for k, rec in enumerate(records):
        assert _eq(got[topics.TAPE][k], rec.emulated.tape)
        assert _eq(got[topics.TRUTH][k], rec.emulated.truth)
        assert got[topics.STATE][k] == rec.state
        assert got[topics.METRICS][k] == FrameMetrics(k, rec.metrics)
        for m in range(m_nodes):
            assert _eq(got[topics.iq(m)][k], rec.emulated.blocks[m])
            assert got[topics.estimate(m)][k] == rec.estimates[m]
    sent = [msg for rec in records for msg in rec.inbox]
    back = [msg for m in range(m_nodes) for msg in got.get(topics.feedback(m), [])]
    key = lambda f: (f.frame, f.node, f.kind)  # noqa: E731
    assert sorted(back, key=key) == sorted(sent, key=key)
    assert log.info.seed == SEED and log.info.policy == POLICY
    assert log.scenario == scenario


def test_counts_match_the_scenario(quick_run):
    scenario, _, path, records = quick_run
    log = open_run_log(path)
    integ = log.scan()
    assert integ.complete and integ.error is None
    k, m = scenario.run.frames, scenario.network.nodes
    st = log.topic_stats
    for t in [topics.TAPE, topics.STATE, topics.TRUTH, topics.METRICS, topics.SCENE]:
        assert st[t].messages == k, t
    assert sum(st[topics.estimate(i)].messages for i in range(m)) == m * k
    assert sum(st[topics.iq(i)].messages for i in range(m)) == m * k
    assert sum(st[topics.range_doppler(i)].messages for i in range(m)) == m * k
    assert st[topics.GEOMETRY].messages == 1
    n_feedback = sum(len(r.inbox) for r in records)
    assert sum(st[t].messages for t in st if t.startswith("/cc/feedback/")) == n_feedback
    assert integ.messages == integ.summary_messages == sum(s.messages for s in st.values())
    times = [msg.log_time for msg in log.messages()]
    assert times == sorted(times)
    assert times[0] == topics.log_time_ns(scenario, 0)


def test_codec_bytes_are_deterministic_and_exact():
    est = NodeEstimate(
        frame=7,
        node=1,
        channel=2,
        detected=False,
        collided=True,
        range_m=None,
        radial_velocity_mps=0.0,
        sin_angle=-0.0,
        sinr_db=None,
        post_sinr_db=math.pi,
        range_sigma_m=None,
        velocity_sigma_mps=None,
        sin_angle_sigma=None,
        noise_power_w=1e-300,
        sensed_power_w=(1.0, 2.5e-12),
        gate_start=1983,
        pointing_rad=-math.pi,
        dwell_mode="search",
        track_losses=2,
        acquisitions=1,
    )
    data = codec.encode(est)
    assert data == codec.encode(est)
    back = codec.decode("crn_hil.NodeEstimate", data)
    assert back == est
    assert back.radial_velocity_mps == 0.0 and back.range_m is None  # presence kept
    assert math.copysign(1.0, back.sin_angle) == -1.0  # -0.0 keeps its sign
    fb = Feedback(frame=-1, node=0, kind="arm", values=(), counted=False)
    assert codec.decode("crn_hil.Feedback", codec.encode(fb)) == fb
    ts = TrackState(3, (1.5, -2.0), (0.0, 3.0), tuple(float(i) for i in range(16)), 0)
    assert codec.decode("crn_hil.TrackState", codec.encode(ts)) == ts


def test_decode_rejects_garbage_without_evaluating():
    for junk in [b"\xff" * 20, b"\x0a\x50abc", b"\x32\x05\x01"]:
        with pytest.raises(RecordingError):
            codec.decode("crn_hil.IQBlock", junk)
    with pytest.raises(RecordingError):
        codec.decode("crn_hil.RunInfo", b"[1, 2]")
    with pytest.raises(RecordingError):
        codec.decode("pickle", b"\x80\x04K\x01.")


def test_topics_and_keys_round_trip():
    for topic in topics.topics_for(3):
        spec = topics.spec_of(topic)
        if not spec.on_bus:
            with pytest.raises(RecordingError):
                topics.key_expr("r1", topic)
            continue
        key = topics.key_expr("r1", topic)
        assert key == "crn/r1" + topic
        assert topics.topic_for_key(key) == ("r1", topic, spec.schema)
        assert spec.schema in codec.SCHEMAS
    assert topics.topic_for_key("crn/r1/run/info") == ("r1", None, "crn_hil.RunInfo")
    with pytest.raises(RecordingError):
        topics.topic_for_key("crn/r1/node/x/iq")


def test_truncated_file_recovers_complete_chunks(quick_run, tmp_path):
    _, _, path, _ = quick_run
    data = path.read_bytes()
    full = open_run_log(path).scan().messages
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    log = open_run_log(cut)
    integ = log.scan()
    assert not integ.complete and 0 < integ.messages < full
    assert integ.valid_bytes <= len(data) // 2
    out = tmp_path / "recovered.mcap"
    recover(cut, out)
    rec = open_run_log(out).scan()
    assert rec.complete and rec.messages == integ.messages


def _run_cli(*args):
    return CliRunner().invoke(cli, list(args))


def test_record_and_info_cli(tmp_path):
    out = tmp_path / "r.mcap"
    summ = tmp_path / "s.json"
    res = _run_cli(
        "record", "--inproc", "--scenario", "quick", "--frames", "5", "--policy", "random",
        "--seed", "1", "--out", str(out), "--summary-json", str(summ), "--quiet",
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert out.exists() and summ.exists() and "frames" in res.output
    again = _run_cli(
        "record", "--inproc", "--scenario", "quick", "--frames", "5", "--out", str(out)
    )
    assert again.exit_code != 0 and "--force" in again.output
    info = _run_cli("info", str(out))
    assert info.exit_code == 0, info.output
    assert "complete" in info.output and "/env/tape" in info.output and "random" in info.output


@pytest.mark.parametrize(
    "content, words",
    [(b"", "empty"), (b"hello, not an mcap file", "not an MCAP"), (None, "does not exist")],
)
def test_info_bad_inputs(tmp_path, content, words):
    p = tmp_path / "bad.mcap"
    if content is not None:
        p.write_bytes(content)
    res = _run_cli("info", str(p))
    assert res.exit_code != 0
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and words in lines[0] and lines[0].startswith("error:")


def test_record_unwritable_path(tmp_path):
    res = _run_cli("record", "--inproc", "--scenario", "quick", "--frames", "2", "--out",
                   str(tmp_path / "no" / "such" / "dir" / "r.mcap"))  # fmt: skip
    assert res.exit_code != 0
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:")


class _Stop(Exception):
    pass


def _reference_prefix(path: Path, frames: int) -> list:
    """Messages of the first ``frames`` frames of the kill test's run, recorded in-process."""
    scenario = load_scenario("quick").with_frames(1400)
    params = resolve_params("random", None)
    geometry = make_geometry(scenario, 2)

    class Until:
        def __init__(self, inner):
            self.inner = inner

        def on_frame(self, rec):
            if rec.frame >= frames:
                raise _Stop
            self.inner.on_frame(rec)

    with RunLogWriter(path) as w:
        w.start(make_run_info(scenario, 2, "random", params))
        with pytest.raises(_Stop):
            run_trial(scenario, "random", 2, params=params,
                      observer=Until(FrameLogger(w, scenario, geometry)))  # fmt: skip
    return [(m.topic, m.log_time, m.data) for m in open_run_log(path).messages()]


def test_kill_9_loses_at_most_the_last_chunk(tmp_path):
    out = tmp_path / "killed.mcap"
    part = part_path(out)  # where a recording is until it is finished
    chunk = 64 * 1024
    proc = subprocess.Popen(
        [str(Path(sys.executable).parent / "crn-hil"), "record", "--inproc", "--scenario", "quick",
         "--frames", "1400", "--policy", "random", "--seed", "2", "--out", str(out),
         "--chunk-size", str(chunk), "--quiet"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if part.exists() and part.stat().st_size > 40 * chunk:
                break
            assert proc.poll() is None, proc.stderr.read().decode()
            time.sleep(0.05)
        else:
            pytest.fail("recording did not grow")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists()
    log = open_run_log(part)
    integ = log.scan()
    assert not integ.complete
    # everything on disk except at most one (possibly partly written) chunk record is read
    lost = integ.file_bytes - integ.valid_bytes
    assert lost < 2 * chunk
    # frames are whole: every frame that has its state has all its per-frame messages
    frames_state = log.topic_stats[topics.STATE].messages
    assert frames_state > 5
    assert log.topic_stats[topics.TAPE].messages >= frames_state - 1
    # what was recovered is exactly the start of the same run recorded without a crash
    got = [(m.topic, m.log_time, m.data) for m in log.messages()]
    ref = _reference_prefix(tmp_path / "ref.mcap", frames_state + 2)
    assert got == ref[: len(got)]
    assert len(ref) > len(got)
    info = _run_cli("info", str(part))
    assert info.exit_code != 0 and "TRUNCATED" in info.output and "recoverable" in info.output
    fixed = tmp_path / "fixed.mcap"
    res = _run_cli("info", str(part), "--recover", str(fixed))
    assert res.exit_code == 0, res.output
    rec = open_run_log(fixed).scan()
    assert rec.complete and rec.messages == integ.messages


def test_layout_refers_to_recorded_topics_and_fields(quick_run):
    import json
    import re

    _, _, path, _ = quick_run
    layout = json.loads((Path(__file__).parents[1] / "layouts" / "crn-hil.json").read_text())
    log = open_run_log(path)
    log.scan()
    recorded = set(log.topic_stats)
    scalars = json.loads(next(log.messages([topics.SCALARS])).data)
    text = json.dumps(layout["configById"])
    for topic in re.findall(r'"(/[a-z_/0-9]+?)(?:\.|")', text):
        node = re.match(r"/viz/node/(\d+)/", topic)
        if node and int(node.group(1)) >= 3:  # the quick profile has 3 nodes
            continue
        assert topics.spec_of(topic) and (topic in recorded), topic
    for field in re.findall(r"/viz/scalars\.([a-z_]+)", text):
        assert field in scalars, field


def test_a_signal_inside_the_writer_is_held_until_the_message_is_stored(tmp_path, monkeypatch):
    """The bus processes' SIGTERM handler raises KeyboardInterrupt. mcap's writer counts a
    message in its statistics before it stores it; a signal landing in between used to
    leave a footer counting a message the file lacked. RunLogWriter holds the signal until
    the write is done, so the file stays consistent."""
    from mcap import _chunk_builder

    scenario = load_scenario("quick")
    info = make_run_info(scenario, 1, "random", resolve_params("random", None))
    store = _chunk_builder.ChunkBuilder.add_message
    calls = []

    def signal_first(self, message):  # between counting and storing
        calls.append(message)
        if len(calls) == 3:
            os.kill(os.getpid(), signal.SIGTERM)
        return store(self, message)

    def interrupt(*_):
        raise KeyboardInterrupt

    monkeypatch.setattr(_chunk_builder.ChunkBuilder, "add_message", signal_first)
    old = signal.signal(signal.SIGTERM, interrupt)
    path = tmp_path / "sig.mcap"
    try:
        with RunLogWriter(path) as w:
            w.start(info)
            with pytest.raises(KeyboardInterrupt):
                for k in range(5):
                    w.write(topics.STATE, k, b"")
    finally:
        signal.signal(signal.SIGTERM, old)
    log = open_run_log(path)
    integ = log.scan()
    assert integ.complete, integ.error
    assert log.topic_stats[topics.STATE].messages == 3  # the one interrupted was stored


def test_a_frame_is_written_in_catalog_order(quick_run):
    _, _, path, _ = quick_run
    order = [e.pattern for e in catalog.RECORDED]
    for k, group in enumerate(_frame_patterns(open_run_log(path))):
        ranks = [order.index(p) for p in group]
        assert ranks == sorted(ranks), (k, group)
        expected = {e.pattern for e in catalog.RECORDED} - {catalog.FEEDBACK.pattern}
        if k > 0:
            expected.discard(catalog.GEOMETRY.pattern)
        assert expected <= set(group), (k, expected - set(group))


def _frame_patterns(log):
    """The catalog pattern of every message, grouped by log time, in file order."""
    groups: dict[int, list[str]] = {}
    for m in log.messages():
        groups.setdefault(m.log_time, []).append(topics.spec_of(m.topic).pattern)
    return list(groups.values())


def test_summary_and_scan_answer_alike(quick_run, tmp_path):
    """A complete file answers counts and metadata from its summary, a cut one by a scan."""
    _, _, path, _ = quick_run
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    full, part = open_run_log(path), open_run_log(cut)
    assert full.summary is not None and part.summary is None
    assert full.message_count(topics.TAPE) == 20
    assert 0 < part.message_count(topics.TAPE) < 20
    assert part.message_count(topics.TAPE) == part.topic_stats[topics.TAPE].messages
    record = full.metadata_record(topics.RUN_METADATA_NAME)
    assert record == part.metadata_record(topics.RUN_METADATA_NAME)
    assert record["policy"] == POLICY and full.metadata_record("nope") is None
