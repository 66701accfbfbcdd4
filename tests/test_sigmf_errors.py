"""Every bad SigMF input through the commands: one ``error:`` line, exit status 2, nothing
written (neither the recording, nor the summary, nor an export directory)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from click.testing import CliRunner
from sigmf_captures import (
    FS,
    LEVELS_DB,
    band_centre,
    band_noise,
    capture_samples,
    small_scenario,
    write_sigmf,
)

from crn_hil.cli.main import cli
from crn_hil.scenario_files import scenario_to_toml


def _meta(path: Path, **fields) -> None:
    doc = json.loads(path.read_text())
    doc["global"].update(fields)
    path.write_text(json.dumps(doc))


def _data(meta: Path) -> Path:
    return meta.with_suffix(".sigmf-data")


def _cut(meta: Path) -> None:
    body = _data(meta).read_bytes()
    _data(meta).write_bytes(body[: len(body) // 8 * 4])  # half, whole ci16_le samples


def _flip(meta: Path) -> None:
    body = bytearray(_data(meta).read_bytes())
    body[4000] ^= 0x01
    _data(meta).write_bytes(bytes(body))


def _narrow(meta: Path) -> None:
    """A 60 MS/s capture centred on channel 1: channels 3 and 4 lie outside it."""
    s = small_scenario()
    z = band_noise(s, 60e6, s.centre_hz(1), 200_000, LEVELS_DB, 1)
    meta.unlink()
    write_sigmf(meta.with_suffix(""), z, 60e6, s.centre_hz(1))


# (how the capture is spoiled, what the error line says)
CASES = {
    "does not cover the channels": (_narrow, "does not cover channel 3"),
    "real datatype": (lambda m: _meta(m, **{"core:datatype": "rf32_le"}), "is real-valued"),
    "unsupported datatype": (
        lambda m: _meta(m, **{"core:datatype": "ci12_le"}),
        "is not valid SigMF metadata",
    ),
    "datatype without byte order": (
        lambda m: _meta(m, **{"core:datatype": "ci16"}),
        "has no byte order; write ci16_le or ci16_be",
    ),
    "mismatched datatype": (
        lambda m: _meta(m, **{"core:datatype": "cf32_le"}),  # the data is ci16_le
        "the datatype or num_channels in the metadata does not match the data",
    ),
    "missing data file": (lambda m: _data(m).unlink(), "is missing; put the .sigmf-data file"),
    "empty data file": (lambda m: _data(m).write_bytes(b""), "holds no samples"),
    "short data file": (_cut, "is shorter than its metadata says"),
    "sha512 mismatch": (_flip, "does not match the core:sha512"),
    "non-SigMF JSON": (lambda m: m.write_text('{"hello": "world"}'), "is JSON but not SigMF"),
    "not JSON": (lambda m: m.write_text("name = 'toml'"), "is not JSON"),
    "no such file": (lambda m: m.unlink(), "does not exist"),
}


@pytest.fixture()
def capture(tmp_path) -> Path:
    """A 4-frame wideband capture of small_scenario(4)'s channels, and the scenario (an odd
    sample count: read as cf32_le, the ci16_le data is not a whole number of samples)."""
    s = small_scenario(4)
    (tmp_path / "s.toml").write_text(scenario_to_toml(s))
    n = capture_samples(s, 4) | 1
    z = band_noise(s, FS, band_centre(s), n, LEVELS_DB, 1)
    return write_sigmf(tmp_path / "cap", z, FS, band_centre(s))


def _refused(args: list, expect: str, written: list[Path]) -> None:
    res = CliRunner().invoke(cli, [str(a) for a in args])
    assert res.exit_code == 2, res.output
    assert res.output.startswith("error: ") and res.output.count("\n") == 1, res.output
    assert expect in res.output, res.output
    assert not [p for p in written if p.exists()], res.output


@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_bad_capture_through_record_and_simulate(case, capture, tmp_path):
    spoil, expect = CASES[case]
    spoil(capture)
    out, summary = tmp_path / "run.mcap", tmp_path / "summary.json"
    common = ["--scenario", tmp_path / "s.toml", "--interference", capture, "--summary-json",
              summary, "--quiet"]  # fmt: skip
    for mode in (["--inproc"], []):  # in-process and distributed: refused before either runs
        _refused(["record", *mode, *common, "--out", out], expect, [out, summary])
    _refused(["simulate", *common], expect, [summary])


def test_capture_too_short_without_loop(capture, tmp_path):
    out = tmp_path / "run.mcap"
    args = ["record", "--inproc", "--scenario", tmp_path / "s.toml", "--interference", capture,
            "--out", out, "--quiet", "--frames", "9"]  # fmt: skip
    _refused(args, "holds 4 frames (cap.sigmf-meta", [out])
    res = CliRunner().invoke(cli, [str(a) for a in [*args, "--interference-loop"]])
    assert res.exit_code == 0, res.output


def test_capture_options_without_a_capture_or_in_a_bad_study(capture, tmp_path):
    out = tmp_path / "run.mcap"
    record = ["record", "--inproc", "--scenario", tmp_path / "s.toml", "--out", out]
    _refused([*record, "--interference-loop"], "go with --interference CAPTURE", [out])
    _refused([*record, "--interference-start", "1"], "go with --interference CAPTURE", [out])
    study = tmp_path / "study.toml"
    for value, expect in [
        ("42", "expected a capture path"),
        ('{ captures = ["cap.sigmf-meta"], loop = "yes" }', "loop = 'yes': expected true"),
        ('{ captures = "cap.sigmf-meta", speed = 2 }', "unknown key 'speed' in interference"),
        ('{ captures = "cap.sigmf-meta", start_s = -1.0 }', "give 0 or more seconds"),
        ('"missing.sigmf-meta"', "missing.sigmf-meta does not exist"),
    ]:
        study.write_text(f'scenario = "s.toml"\npolicies = ["oracle"]\ninterference = {value}\n')
        summary = tmp_path / "study.json"
        _refused(["simulate", "--study", study, "--summary-json", summary], expect, [summary])


def test_bad_export_paths(tmp_path, capture):
    rec = tmp_path / "run.mcap"
    args = ["record", "--inproc", "--scenario", tmp_path / "s.toml", "--out", rec, "--quiet"]
    res = CliRunner().invoke(cli, [str(a) for a in [*args, "--frames", "2"]])
    assert res.exit_code == 0, res.output
    before = sorted(p.name for p in tmp_path.iterdir())
    for target, expect in [
        (rec, "would replace the recording"),
        (tmp_path, "would replace the recording"),
        (tmp_path / "none" / "out", "does not exist"),
    ]:
        _refused(["export", rec, "--sigmf", target, "--force"], expect, [])
    _refused(["export", capture, "--sigmf", tmp_path / "x"], "not an MCAP file", [tmp_path / "x"])
    _refused(["export", tmp_path / "no.mcap", "--sigmf", tmp_path / "x"], "does not exist", [])
    assert sorted(p.name for p in tmp_path.iterdir()) == before and rec.stat().st_size > 0


def test_a_capture_is_an_input_no_output_may_replace(capture, tmp_path):
    data = capture.with_suffix(".sigmf-data")
    before = data.read_bytes()
    common = ["--scenario", tmp_path / "s.toml", "--interference", capture, "--force"]
    _refused(["record", "--inproc", *common, "--out", data], "is the input", [])
    _refused(["simulate", *common, "--summary-json", capture], "is the input", [])
    assert data.read_bytes() == before and capture.read_text().startswith("{")


def test_a_fifo_for_metadata_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "pipe.sigmf-meta"
    os.mkfifo(fifo)
    s = small_scenario(4)
    (tmp_path / "s.toml").write_text(scenario_to_toml(s))
    out = tmp_path / "run.mcap"
    args = ["record", "--inproc", "--scenario", tmp_path / "s.toml", "--interference", fifo,
            "--out", out]  # fmt: skip
    _refused(args, "is not a regular file (a pipe or a device)", [out])
