"""The time base of a recording: Unix-epoch log times from the scenario's start time, the
same file for the same run, what ``info`` says, what a replay keeps."""

from __future__ import annotations

import tomllib

import pytest
from click.testing import CliRunner

from crn_hil.cli.main import cli
from crn_hil.errors import ScenarioError
from crn_hil.io.log import topics
from crn_hil.io.log.reader import open_run_log
from crn_hil.scenario import scenario_from_dict
from crn_hil.scenario_files import load_scenario, scenario_to_toml
from crn_hil.timebase import DEFAULT_START_TIME, unix_ns, utc_of_ns

JAN_2024_NS = 1_704_067_200 * 10**9  # 2024-01-01T00:00:00Z
JUNE_2025_NS = 1_748_779_200 * 10**9  # 2025-06-01T12:00:00Z


def _cli(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def _record(out, *extra, frames=6, policy="h-etp"):
    res = _cli("record", "--inproc", "--scenario", "quick", "--frames", frames, "--policy",
               policy, "--seed", 2, "--out", out, "--quiet", *extra)  # fmt: skip
    assert res.exit_code == 0, res.output
    return out


def test_two_recordings_of_the_same_run_are_the_same_file(tmp_path):
    a = _record(tmp_path / "a.mcap", frames=30)
    b = _record(tmp_path / "b.mcap", frames=30)
    assert a.read_bytes() == b.read_bytes()
    c = _record(tmp_path / "c.mcap", "--start-time", "2024-01-01T00:00:01Z", frames=30)
    assert c.read_bytes() != a.read_bytes()  # the start time is an input like any other


def test_log_times_are_unix_epoch_ns_from_the_start_time(tmp_path):
    scenario = load_scenario("quick")
    default = open_run_log(_record(tmp_path / "d.mcap"))
    first = next(default.messages()).log_time
    assert first == JAN_2024_NS + round(0.5 * scenario.frame_s * 1e9) == 1704067200026214400
    assert default.info.start_time_utc == DEFAULT_START_TIME == scenario.run.start_time

    out = _record(tmp_path / "s.mcap", "--start-time", "2025-06-01T14:00:00+02:00")
    log = open_run_log(out)
    shifted = log.scenario
    assert log.info.start_time_utc == shifted.run.start_time == "2025-06-01T12:00:00Z"
    assert topics.start_ns(shifted) == unix_ns(shifted.run.start_time) == JUNE_2025_NS
    times = {m.topic: [] for m in log.messages()}
    for m in log.messages():
        times[m.topic].append(m.log_time)
    k = shifted.run.frames
    expected = [JUNE_2025_NS + round((f + 0.5) * shifted.frame_s * 1e9) for f in range(k)]
    assert times[topics.STATE] == expected  # one time base: every frame at its middle
    assert set(t for ts in times.values() for t in ts) == set(expected)
    assert [topics.frame_of_log_time(shifted, t) for t in expected] == list(range(k))

    info = _cli("info", out)
    assert info.exit_code == 0, info.output
    lines = info.output.splitlines()
    assert "start time  2025-06-01T12:00:00Z (frame 0 starts; [run] start_time)" in lines
    assert (
        "log times   2025-06-01T12:00:00.026214400Z .. "
        f"{utc_of_ns(expected[-1])} (mid-frame)" in lines
    )
    assert f"            first {expected[0]} ns since the Unix epoch, last {expected[-1]}" in lines


def test_a_replay_keeps_the_recordings_start_time(tmp_path):
    rec = _record(tmp_path / "r.mcap", "--start-time", "2025-06-01T12:00:00Z")
    out = tmp_path / "replay.mcap"
    res = _cli("replay", rec, "--policy", "c-etc", "--out", out, "--quiet")
    assert res.exit_code == 0, res.output
    a, b = open_run_log(rec), open_run_log(out)
    assert b.info.start_time_utc == a.info.start_time_utc == "2025-06-01T12:00:00Z"
    assert [m.log_time for m in b.messages([topics.STATE])] == [
        m.log_time for m in a.messages([topics.STATE])
    ]


@pytest.mark.parametrize(
    "value, words",
    [
        ("2025-06-01", "no time zone: add Z for UTC"),
        ("2025-06-01T12:00:00", "no time zone"),
        ("yesterday", "expected an ISO 8601 UTC time"),
        ("1969-12-31T23:59:59Z", "out of range"),
        ("2100-01-01T00:00:00Z", "out of range"),
    ],
)
def test_a_bad_start_time_is_one_error_line(tmp_path, value, words):
    res = _cli("record", "--inproc", "--scenario", "quick", "--frames", 2, "--start-time",
               value, "--out", tmp_path / "x.mcap")  # fmt: skip
    assert res.exit_code == 2 and not (tmp_path / "x.mcap").exists()
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --start-time") and words in lines[0]
    with pytest.raises(ScenarioError, match=r"\[run\] start_time"):
        scenario_from_dict({"run": {"start_time": value}})


def test_the_scenario_file_holds_the_start_time_and_it_round_trips():
    s = scenario_from_dict(tomllib.loads("[run]\nstart_time = 2025-06-01T14:30:00.25+02:00\n"))
    assert s.run.start_time == "2025-06-01T12:30:00.250000Z"
    again = scenario_from_dict(tomllib.loads(scenario_to_toml(s)))
    assert again == s and again.to_dict()["run"]["start_time"] == s.run.start_time
    assert unix_ns(s.run.start_time) == JUNE_2025_NS + 30 * 60 * 10**9 + 250_000_000
