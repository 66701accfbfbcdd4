"""Foxglove's own TypeScript reader (@mcap/core under Node) reads a crn-hil recording:
every message of every channel decodes with its schema, every foxglove.* message validates
against @foxglove/schemas, and the counts agree with the Python reader; the layout record
decodes and every path its panels name resolves; the events decode as Python reads them;
the log times are on the Unix epoch."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
from click.testing import CliRunner
from log_events import recorded_events

from crn_hil.cli.main import cli
from crn_hil.io.log import codec, layout, topics
from crn_hil.io.log.events import INFO, WARNING
from crn_hil.io.log.layout import NODE_SERIES
from crn_hil.io.log.reader import open_run_log, trial_result_from_log

JS_DIR = Path(__file__).parent / "js"


@pytest.fixture(scope="module")
def node_js() -> str:
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip("node/npm not installed")
    if not (JS_DIR / "node_modules" / "@mcap" / "core").is_dir():
        res = subprocess.run(
            [npm, "ci", "--no-audit", "--no-fund", "--silent"],
            cwd=JS_DIR,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert res.returncode == 0, f"npm ci failed: {res.stderr[-2000:]}"
    return node


def _validate(node: str, path: Path, *extra: str) -> tuple[int, dict]:
    res = subprocess.run(
        [node, str(JS_DIR / "validate_mcap.mjs"), str(path), "--json", *extra],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode in (0, 1), res.stderr
    return res.returncode, json.loads(res.stdout)


def test_foxglove_reader_decodes_and_validates_everything(node_js, tmp_path):
    out = tmp_path / "short.mcap"
    res = CliRunner().invoke(
        cli,
        ["record", "--inproc", "--scenario", "quick", "--frames", "12", "--policy", "random",
         "--seed", "5", "--out", str(out), "--quiet", "--chunk-size", "65536"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    code, report = _validate(node_js, out)
    assert report["failures"] == [] and code == 0
    assert report["mode"] == "indexed"
    log = open_run_log(out)
    log.scan()
    py_counts = {t: s.messages for t, s in log.topic_stats.items()}
    js_counts = {t: v["messages"] for t, v in report["topics"].items()}
    assert js_counts == py_counts
    schemas = {v["schema"] for v in report["topics"].values()}
    assert {"foxglove.SceneUpdate", "foxglove.RawImage", "crn_hil.TapeFrame"} <= schemas
    assert all(v["failed"] == 0 for v in report["topics"].values())

    # a truncated copy: the stream fallback reads the complete chunks, and says it is cut
    cut = tmp_path / "cut.mcap"
    data = out.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    code, report = _validate(node_js, cut)
    assert code == 1 and report["mode"] == "stream" and report["truncated"]
    assert report["total"] == open_run_log(cut).scan().messages


def _record(out, *extra):
    res = CliRunner().invoke(
        cli,
        ["record", "--inproc", "--scenario", "quick", "--frames", "40", "--policy", "h-etp",
         "--seed", "1", "--out", str(out), "--quiet", *extra],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    return out


def test_foxglove_reader_decodes_the_layout_the_events_and_epoch_times(node_js, tmp_path):
    out = _record(tmp_path / "events.mcap", "--start-time", "2025-06-01T12:00:00Z")
    code, report = _validate(node_js, out)
    assert report["failures"] == [] and code == 0
    assert report["metadata"] == ["crn-hil.run", "foxglove.layout"]

    lay = report["layout"]  # as @mcap/core read the record: key "", foxglove-sdk's JSON
    assert lay["keys"] == [""] and lay["version"] == 1
    assert lay["panels"] == ["ThreeDee", "Image", *["Plot"] * 5, "StateTransitions", "Log"]
    paths = {topics.EVENTS, topics.SCENE, *(f"{topics.SCALARS}.{f}[2]" for f, _ in NODE_SERIES)}
    assert paths <= set(lay["paths"])

    events = [(int(e["log_time"]), e["level"], e["name"], e["message"]) for e in report["events"]]
    ours = [(e.log_time, e.level, e.name, e.message) for e in recorded_events(out)]
    assert events == ours and all(e.stamp_ns == e.log_time for e in recorded_events(out))
    scenario = open_run_log(out).scenario
    commits = [e for e in events if e[2] == "cc" and "commit" in e[3]]
    assert len(commits) == 1 and commits[0][1] == INFO and "commit to the matching" in commits[0][3]
    k = int(commits[0][3].split()[1].rstrip(":"))
    assert commits[0][0] == topics.log_time_ns(scenario, k)
    assert any(e[1] == WARNING and "missed detection" in e[3] for e in events)
    _assert_events_follow_the_recorded_data(out, events)

    assert report["topics"][topics.EVENTS]["schema"] == "foxglove.Log"
    first, last = int(report["first_log_time"]), int(report["last_log_time"])
    assert first == 1_748_779_200_026_214_400  # 2025-06-01T12:00:00Z + half a frame, in ns
    assert last == topics.log_time_ns(scenario, 39)


def _frame_of(event) -> int:
    return int(event[3].split()[1].rstrip(":"))


def _assert_events_follow_the_recorded_data(out, events):
    """The commit, the track's losses and the nodes' own tracks among the events Foxglove's
    reader decoded are where the recording's metrics and estimates put them."""
    log, result = open_run_log(out), trial_result_from_log(out)
    cc = [(_frame_of(e), e[3].split(": ")[1]) for e in events if e[2] == "cc"]
    lost = result.per_frame["track_lost"]
    flips = [k for k in range(len(lost)) if lost[k] != (k > 0 and lost[k - 1])]
    assert [k for k, what in cc if what.startswith("track")] == flips and flips
    assert [k for k, what in cc if what.startswith("commit")] == [result.extras["commit_frame"]]
    for m in range(log.scenario.network.nodes):
        ests = [codec.decode(r.schema, r.data) for r in log.messages([topics.estimate(m)])]
        counts = [(0, 0)] + [(e.track_losses, e.acquisitions) for e in ests]
        grew = [e.frame for e, a, b in zip(ests, counts, counts[1:], strict=False) if a != b]
        own = [_frame_of(e) for e in events if e[2] == f"node/{m}" and "the target" in e[3]]
        assert own == grew
    assert any("acquired the target" in e[3] for e in events)


def test_foxglove_reader_refuses_a_layout_path_that_does_not_resolve(
    node_js, tmp_path, monkeypatch
):
    good = layout.layout_metadata

    def broken(nodes):
        md = good(nodes)
        return {"": md[""].replace("node_state[0]", "no_such_field[0]")}

    monkeypatch.setattr(layout, "layout_metadata", broken)
    out = _record(tmp_path / "broken.mcap")
    code, report = _validate(node_js, out)
    assert code == 1
    assert report["failures"] == [
        "foxglove.layout: /viz/scalars.no_such_field[0] does not resolve on a /viz/scalars message"
    ]
