"""Files in and out: the damaged/crafted corpus, atomic outputs, integrity, bounded parsing.

Every command on every file of ``tests/corpus`` (made by ``tests/corpus/make_corpus.py``)
ends with exit status 0 or 2 and, on 2, one ``error:`` line: no traceback, no hang.
"""

from __future__ import annotations

import os
import random
import shutil
import tomllib
from pathlib import Path

import pytest
from click.testing import CliRunner

from crn_hil.cli.main import cli
from crn_hil.errors import RecordingError
from crn_hil.files import atomic_output, check_outputs, part_path, write_atomic
from crn_hil.io.log.parse import RecordScanner, layout
from crn_hil.io.log.reader import open_run_log
from crn_hil.io.log.recover import frame_ranges, recover
from crn_hil.io.log.run_info import RUN_METADATA_NAME
from crn_hil.io.log.tape import RecordedTape

CORPUS = Path(__file__).parent / "corpus"
MCAPS = sorted((CORPUS / "mcap").glob("*.mcap"))
SCENARIOS = sorted((CORPUS / "scenario").glob("*.toml"))
BASE = CORPUS / "mcap" / "base.mcap"


def run(*args: object):
    return CliRunner().invoke(cli, [str(a) for a in args])


def assert_clean(res) -> None:
    """Exit 0, or exit 2 with exactly one ``error:`` line on stderr; never an exception."""
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        raise res.exception
    assert res.exit_code in (0, 2), res.output
    if res.exit_code == 2:
        lines = [ln for ln in res.stderr.splitlines() if ln.startswith("error:")]
        assert len(lines) == 1 and "Traceback" not in res.output, res.stderr
        assert "\x1b" not in res.stderr


# -- the corpus -----------------------------------------------------------------------------
@pytest.mark.parametrize("path", MCAPS, ids=lambda p: p.stem)
@pytest.mark.parametrize("command", ["info", "recover", "replay"])
def test_every_command_on_every_corpus_file_ends_cleanly(path, command, tmp_path):
    if command == "info":
        res = run("info", path)
    elif command == "recover":
        res = run("info", path, "--recover", tmp_path / "r.mcap")
    else:
        res = run("replay", path, "--frames", 1, "--quiet", "--out", tmp_path / "o.mcap")
    assert_clean(res)
    assert "\x1b" not in res.stdout
    if res.exit_code == 0 and command != "info":  # whatever was written is a valid file
        out = tmp_path / ("r.mcap" if command == "recover" else "o.mcap")
        integ = open_run_log(out, check_metadata=False).scan()
        assert integ.error is None and not integ.skipped  # damaged metadata is kept as is
    assert not list(tmp_path.glob("*.part")) and not list(tmp_path.glob(".*.tmp"))


@pytest.mark.parametrize(
    "name, info_ok, replay_ok, words",
    [
        ("base", True, True, ""),
        ("flip-metadata", False, False, "DAMAGED"),
        ("flip-metadata-length", False, False, "a field runs past the end of its record"),
        ("flip-chunk-data", False, True, "DAMAGED"),
        ("flip-chunk-length", False, True, "DAMAGED"),
        ("zstd-header", False, True, "does not decompress"),
        ("bomb", False, False, "refused"),
        ("zeros-after-start", False, False, "unknown record opcode 0x00"),
        ("meta-seed-negative", False, False, "seed = '-1'"),
        ("meta-params-list", False, False, "params is list"),
        ("meta-params-infinity", False, False, "Infinity"),
        ("meta-scenario-not-object", False, False, "scenario is list"),
        ("meta-format-other", False, False, "format"),
    ],
)
def test_corpus_files_are_judged_as_they_should(name, info_ok, replay_ok, words):
    info = run("info", CORPUS / "mcap" / f"{name}.mcap")
    assert (info.exit_code == 0) == info_ok, info.output
    assert words in info.output
    rep = run("replay", CORPUS / "mcap" / f"{name}.mcap", "--frames", 1, "--quiet")
    assert (rep.exit_code == 0) == replay_ok, rep.output


def test_terminal_escapes_from_a_recording_are_shown_not_obeyed():
    res = run("info", CORPUS / "mcap" / "meta-run-id-ansi.mcap")
    assert "\x1b" not in res.output and "\r" not in res.output
    assert "\\x1b[2J" in res.stdout


def test_recover_goes_past_a_metadata_record_with_a_broken_length(tmp_path):
    res = run("info", CORPUS / "mcap" / "flip-metadata-length.mcap", "--recover", tmp_path / "r")
    assert res.exit_code == 0 and "skipped     " in res.stdout
    whole = open_run_log(BASE).scan().messages
    assert open_run_log(tmp_path / "r", check_metadata=False).scan().messages == whole


def test_unknown_schema_id_drops_its_channel_in_recover(tmp_path):
    res = run("info", CORPUS / "mcap" / "unknown-schema-id.mcap", "--recover", tmp_path / "r.mcap")
    assert res.exit_code == 0 and "dropped     1 messages" in res.stdout


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_every_corpus_scenario_ends_cleanly(path):
    assert_clean(run("scenario", "--scenario", path))


def test_scenario_limits_and_calibration():
    memory = run("scenario", "--scenario", CORPUS / "scenario" / "calibration-memory.toml")
    assert memory.exit_code == 2 and "calibration_frames <= 4096" in memory.stderr
    extreme = CORPUS / "scenario" / "extreme-calibration.toml"
    res = run("simulate", "--scenario", extreme, "--policy", "random", "--quiet")
    assert res.exit_code == 0, res.output


def test_a_crafted_name_cannot_inject_toml(tmp_path):
    res = run("scenario", "--scenario", CORPUS / "scenario" / "name-injection.toml")
    doc = tomllib.loads(res.stdout)
    assert "evil" not in doc and doc["name"] == 'x"\\n[evil]\\nkey = 1\\n#'
    again = tmp_path / "again.toml"
    again.write_text(res.stdout)
    assert run("scenario", "--scenario", again).stdout == res.stdout


def test_fifos_are_refused_not_waited_on(tmp_path):
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    res = run("scenario", "--scenario", fifo)
    assert res.exit_code == 2 and "not a regular file" in res.stderr
    rec = tmp_path / "pipe.mcap"
    os.mkfifo(rec)
    for args in (["info", rec], ["replay", rec]):
        res = run(*args)
        assert res.exit_code == 2 and "not a regular file" in res.stderr


def test_two_gib_of_zeros_after_a_valid_start_is_read_no_further(tmp_path):
    data = BASE.read_bytes()
    first_chunk = next(p for op, p, _ in layout(data) if op == 0x06)
    path = tmp_path / "zeros.mcap"
    path.write_bytes(data[:first_chunk])
    os.truncate(path, first_chunk + (2 << 30))  # sparse: no disk used
    res = run("info", path)
    assert res.exit_code == 2 and "unknown record opcode 0x00" in res.stdout


# -- integrity -------------------------------------------------------------------------------
def test_data_crc_is_written_and_every_metadata_flip_is_found(tmp_path):
    data = BASE.read_bytes()
    with open(BASE, "rb") as f:
        scanner = RecordScanner(f, len(data))
        ends = [rec for rec, _ in scanner if type(rec).__name__ == "DataEnd"]
    assert ends and ends[0].data_section_crc != 0 and scanner.data_crc_ok
    _, pos, length = next(r for r in layout(data) if r[0] == 0x0C)
    rng = random.Random(13)
    for i in range(10):
        b = bytearray(data)
        b[pos + 9 + rng.randrange(length)] ^= 1 << rng.randrange(8)
        path = tmp_path / f"flip{i}.mcap"
        path.write_bytes(b)
        with pytest.raises(RecordingError):
            open_run_log(path)  # replay's way in
        assert run("info", path).exit_code == 2


def test_recover_skips_a_damaged_early_chunk_and_keeps_the_later_ones(tmp_path):
    data = BASE.read_bytes()
    chunks = [(p, n) for op, p, n in layout(data) if op == 0x06]
    p, n = chunks[1]
    b = bytearray(data)
    b[p + n] ^= 0x10  # a byte of the second chunk's compressed data
    src = tmp_path / "flip.mcap"
    src.write_bytes(b)
    whole = open_run_log(BASE).scan().messages
    before = sum(1 for _ in open_run_log(src).messages())  # a strict read stops at the damage
    done = recover(src, tmp_path / "fixed.mcap")
    assert done.skipped and done.skipped[0].offset == p
    assert before < done.messages < whole  # the chunks after the damage are kept
    assert done.missing_frames and done.missing_frames[-1] < 3
    fixed = open_run_log(tmp_path / "fixed.mcap").scan()
    assert fixed.complete and fixed.messages == done.messages


def test_tape_end_names_the_frame_it_could_not_read():
    log = open_run_log(CORPUS / "mcap" / "cut-mid-chunk.mcap")
    tape = RecordedTape(log, log.scenario, frames=4, prefetch=False)
    tape.frame(0)
    with pytest.raises(RecordingError, match="before frame 1"):
        tape.frame(1)


def test_frame_ranges():
    assert frame_ranges([0, 1, 2, 5, 7, 8]) == "0..2, 5, 7..8"


# -- outputs ---------------------------------------------------------------------------------
@pytest.fixture()
def rec(tmp_path):
    path = tmp_path / "q.mcap"
    shutil.copy(BASE, path)
    return path


def test_summary_json_may_not_be_the_input_or_another_output(rec, tmp_path):
    before = rec.read_bytes()
    res = run("replay", rec, "--frames", 1, "--summary-json", rec, "--quiet")
    assert res.exit_code == 2 and "the same file" in res.stderr
    res = run("replay", rec, "--frames", 1, "--summary-json", rec, "--force", "--quiet")
    assert res.exit_code == 2 and rec.read_bytes() == before
    x = tmp_path / "x.mcap"
    res = run("record", "--inproc", "--scenario", "quick", "--frames", 2, "--out", x,
              "--summary-json", tmp_path / "." / "x.mcap", "--quiet")  # fmt: skip
    assert res.exit_code == 2 and "is also --out" in res.stderr and not x.exists()


def test_summary_json_follows_the_force_rule(rec, tmp_path):
    summary = tmp_path / "s.json"
    summary.write_text("keep me")
    for args in (
        ["replay", rec, "--frames", 1, "--quiet"],
        ["simulate", "--scenario", "quick", "--frames", 2, "--policy", "random", "--quiet"],
        ["record", "--inproc", "--scenario", "quick", "--frames", 2, "--out", tmp_path / "n.mcap",
         "--quiet"],
    ):  # fmt: skip
        res = run(*args, "--summary-json", summary)
        assert res.exit_code == 2 and "already exists" in res.stderr
        assert summary.read_text() == "keep me"
    res = run("replay", rec, "--frames", 1, "--quiet", "--summary-json", summary, "--force")
    assert res.exit_code == 0 and summary.read_text().startswith("{")


def test_a_hard_link_of_the_input_is_refused_even_with_force(rec, tmp_path):
    link = tmp_path / "link.mcap"
    os.link(rec, link)
    before = rec.read_bytes()
    for args in (["replay", rec, "--frames", 1, "--out", link], ["info", rec, "--recover", link]):
        res = run(*args, "--force")
        assert res.exit_code == 2 and "the same file" in res.stderr
        assert rec.read_bytes() == before


def test_a_replay_that_fails_midway_leaves_the_previous_file(tmp_path):
    good = tmp_path / "good.mcap"
    good.write_bytes(b"the previous good file")
    bad = CORPUS / "mcap" / "flip-chunk-data.mcap"
    res = run("replay", bad, "--out", good, "--force", "--quiet")
    assert res.exit_code == 2 and "damaged" in res.stderr
    assert good.read_bytes() == b"the previous good file"
    assert not part_path(good).exists() and sorted(p.name for p in tmp_path.iterdir()) == [
        "good.mcap"
    ]


def test_a_stopped_recording_part_is_kept_unless_forced(tmp_path):
    out = tmp_path / "r.mcap"
    part_path(out).write_bytes(b"a recording that was killed")
    res = run("record", "--inproc", "--scenario", "quick", "--frames", 2, "--out", out, "--quiet")
    assert res.exit_code == 2 and "stopped before it finished" in res.stderr
    assert part_path(out).read_bytes() == b"a recording that was killed"
    res = run("record", "--inproc", "--scenario", "quick", "--frames", 2, "--out", out,
              "--quiet", "--force")  # fmt: skip
    assert res.exit_code == 0 and open_run_log(out).scan().complete
    assert not part_path(out).exists()


def test_atomic_output_keeps_the_old_file_on_error(tmp_path):
    dst = tmp_path / "out.txt"
    dst.write_text("old")
    with pytest.raises(ZeroDivisionError), atomic_output(dst) as tmp:
        tmp.write_text("half")
        1 / 0  # noqa: B018
    assert dst.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]
    write_atomic(dst, "new")
    assert dst.read_text() == "new" and oct(dst.stat().st_mode & 0o777) != oct(0o600)


def test_check_outputs_refuses_what_would_destroy_something(tmp_path):
    src = tmp_path / "in.mcap"
    src.write_bytes(b"x")
    with pytest.raises(RecordingError, match="the same file"):
        check_outputs({"--out": tmp_path / "." / "in.mcap"}, [src], force=True)
    with pytest.raises(RecordingError, match="is also"):
        check_outputs({"--out": tmp_path / "a", "--summary-json": tmp_path / "a"})
    with pytest.raises(RecordingError, match="does not exist"):
        check_outputs({"--out": tmp_path / "nodir" / "a"})
    with pytest.raises(RecordingError, match="directory"):
        check_outputs({"--out": tmp_path})
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(RecordingError, match="not a regular file"):
        check_outputs({"--out": tmp_path / "fifo"}, force=True)
    check_outputs({"--out": tmp_path / "new", "--summary-json": None}, [src])


def test_the_run_metadata_has_its_digest():
    md = open_run_log(BASE).metadata[RUN_METADATA_NAME]
    assert len(md["crn:sha256"]) == 64
