"""SigMF through the commands: ``record``/``simulate --interference``, study files, ``info``,
``replay`` on a captured tape, ``export --sigmf``, and every bad input as one error line.

The captures are synthesised here (``test_sigmf``'s helpers: band-limited noise per
channel at known levels) and written with the ``sigmf`` package.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import sigmf.validate
from click.testing import CliRunner
from sigmf_captures import (
    FS,
    LEVELS_DB,
    band_noise,
    capture_dir,
    capture_samples,
    small_scenario,
    write_sigmf,
)
from test_startup import imported

from crn_hil.cli.main import cli
from crn_hil.io.log import topics
from crn_hil.io.log.diff import first_difference
from crn_hil.io.log.reader import open_run_log
from crn_hil.io.sigmf_files.export import read_frames
from crn_hil.scenario_files import scenario_to_toml

FRAMES = 24


def run(*args: str) -> tuple[int, str]:
    res = CliRunner().invoke(cli, [str(a) for a in args])
    assert "Traceback" not in res.output, res.output
    return res.exit_code, res.output


def ok(*args: str) -> str:
    code, out = run(*args)
    assert code == 0, out
    return out


@pytest.fixture(scope="module")
def capdir(tmp_path_factory) -> Path:
    """small.toml (quick profile, 12-PRI frames, 24 frames) and wide.sigmf-meta: steady
    band-limited noise at LEVELS_DB (dB of full scale) in each of its 5 channels."""
    return capture_dir(tmp_path_factory.mktemp("capdir"), FRAMES, 1)


def record_args(capdir: Path, out: Path, *extra: str) -> list[str]:
    return ["record", "--inproc", "--scenario", capdir / "small.toml", "--out", out, "--quiet",
            "--interference", capdir / "wide.sigmf-meta", *extra]  # fmt: skip


@pytest.fixture(scope="module")
def recorded(capdir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rec") / "run.mcap"
    summary = out.with_suffix(".json")
    ok(*record_args(capdir, out, "--policy", "oracle", "--summary-json", summary))
    return out


def test_record_keeps_the_capture_metadata_and_its_levels(recorded):
    md = open_run_log(recorded).info.extra["interference"]
    (cap,) = md["captures"]
    assert cap["meta_file"] == "wide.sigmf-meta" and cap["datatype"] == "ci16_le"
    assert cap["hw"] == "synthesised SDR" and cap["description"] == "test capture"
    assert cap["datetime"] == "2024-05-01T12:00:00Z" and cap["frequency_hz"] == 2.393e9
    assert len(cap["sha512"]) == 128 and cap["sha512_checked"] is True
    assert md["channel_plan"] == [0] * 5 and md["capture_frames"] == FRAMES
    assert md["reference"] == "median-sinr" and md["loop"] is False and md["start_s"] == 0.0
    # the tape's levels are the capture's, moved by the one offset
    log = open_run_log(recorded)
    tapes = [m for _, _, m in log.decoded([topics.TAPE])]
    assert [t.frame for t in tapes] == list(range(FRAMES))
    level_db = 10 * np.log10(np.mean([t.level_w for t in tapes], axis=0)) - md["offset_db"]
    assert np.all(np.abs(level_db - LEVELS_DB) < 0.5), level_db - LEVELS_DB
    summary = json.loads(recorded.with_suffix(".json").read_text())
    assert summary["interference"]["trials"] == [
        {"trial": 0, "seed": 0, "offset_db": md["offset_db"]}
    ]
    assert "sources" not in summary["interference"]  # no absolute paths in a summary


def test_info_prints_the_capture(recorded):
    out = ok("info", recorded)
    assert "interference captured: 1 capture(s); offset" in out and "(median-sinr)" in out
    assert "wide.sigmf-meta: ci16_le, 120.000 MS/s at 2.393000 GHz" in out
    assert "channels 0, 1, 2, 3, 4" in out and "hw: synthesised SDR" in out
    assert "datetime: 2024-05-01T12:00:00Z" in out and "(checked)" in out


def test_replay_on_a_captured_tape_is_byte_identical(recorded, tmp_path):
    again = tmp_path / "again.mcap"
    ok("replay", recorded, "--policy", "oracle", "--out", again, "--quiet")
    assert first_difference(recorded, again) is None
    summary = tmp_path / "all.json"
    ok("replay", recorded, "--policy", "h-etp", "--policy", "mc", "--summary-json", summary,
       "--quiet")  # fmt: skip
    doc = json.loads(summary.read_text())
    assert [r["policy"] for r in doc["runs"]] == ["h-etp", "mc"]
    assert doc["replay"]["replay_of"]["interference"]["captures"][0]["hw"] == "synthesised SDR"


def test_record_and_simulate_are_deterministic(capdir, recorded, tmp_path):
    other = tmp_path / "b.mcap"
    ok(*record_args(capdir, other, "--policy", "oracle"))
    assert first_difference(recorded, other) is None
    docs = []
    for name in ("a.json", "b.json"):
        ok("simulate", "--scenario", capdir / "small.toml", "--interference",
           capdir / "wide.sigmf-meta", "--policy", "oracle", "--policy", "random", "--trials",
           "2", "--summary-json", tmp_path / name, "--quiet")  # fmt: skip
        docs.append((tmp_path / name).read_bytes())
    assert docs[0] == docs[1]
    doc = json.loads(docs[0])
    offsets = [t["offset_db"] for t in doc["interference"]["trials"]]
    assert len(set(offsets)) == 2  # calibrated on each trial's own geometry
    oracle = [r for r in doc["runs"] if r["policy"] == "oracle"]
    quietest = sorted(np.argsort(LEVELS_DB)[:3].tolist())
    assert all(sorted(c) == quietest for r in oracle for c in r["channels"])


def test_one_capture_per_channel_given_repeatedly_or_as_a_collection(tmp_path):
    from sigmf import SigMFCollection

    s = small_scenario(4)
    (tmp_path / "s.toml").write_text(scenario_to_toml(s))
    names = []
    for ch, lev in enumerate(LEVELS_DB):
        one = np.full(5, -200.0)
        one[ch] = lev
        fc = s.centre_hz(ch) + 1e6
        z = band_noise(s, 30e6, fc, capture_samples(s, 4, 30e6), one, 10 + ch)
        names.append(write_sigmf(tmp_path / f"ch{ch}", z, 30e6, fc).name)
    SigMFCollection(metafiles=names, base_path=tmp_path).tofile(tmp_path / "all")
    common = ["simulate", "--scenario", tmp_path / "s.toml", "--policy", "oracle", "--quiet"]
    repeated = [a for n in names for a in ("--interference", tmp_path / n)]
    ok(*common, *repeated, "--summary-json", tmp_path / "a.json")
    ok(*common, "--interference", tmp_path / "all.sigmf-collection", "--summary-json",
       tmp_path / "b.json")  # fmt: skip
    a, b = (json.loads((tmp_path / n).read_text()) for n in ("a.json", "b.json"))
    assert a["runs"] == b["runs"] and a["interference"]["channel_plan"] == [0, 1, 2, 3, 4]


def test_a_study_file_names_the_capture(capdir, tmp_path):
    study = tmp_path / "study.toml"
    study.write_text(
        f'scenario = "{capdir / "small.toml"}"\npolicies = ["oracle", "random"]\ntrials = 1\n'
        f'[interference]\ncaptures = ["{capdir / "wide.sigmf-meta"}"]\nloop = false\n'
    )
    ok("simulate", "--study", study, "--summary-json", tmp_path / "study.json", "--quiet")
    ok("simulate", "--scenario", capdir / "small.toml", "--policy", "oracle", "--policy",
       "random", "--interference", capdir / "wide.sigmf-meta", "--summary-json",
       tmp_path / "plain.json", "--quiet")  # fmt: skip
    a, b = (json.loads((tmp_path / n).read_text()) for n in ("study.json", "plain.json"))
    assert a["runs"] == b["runs"] and a["interference"] == b["interference"]
    assert a["study"]["interference"]["captures"] == [str(capdir / "wide.sigmf-meta")]
    # a path relative to the study file, as a plain string
    (capdir / "rel.toml").write_text(
        'scenario = "small.toml"\npolicies = ["oracle"]\ninterference = "wide.sigmf-meta"\n'
    )
    ok("simulate", "--study", capdir / "rel.toml", "--frames", "3", "--quiet")
    code, out = run("simulate", "--study", study, "--interference", capdir / "wide.sigmf-meta")
    assert code == 2 and "--study sets the scenario, the policies and the interference" in out


def test_a_short_capture_is_refused_unless_looped(capdir, tmp_path):
    out = tmp_path / "long.mcap"
    code, msg = run(*record_args(capdir, out, "--frames", "40", "--summary-json", tmp_path / "s"))
    assert code == 2 and msg.count("\n") == 1, msg
    assert f"the capture holds {FRAMES} frames" in msg and "the run has 40" in msg
    assert "--interference-loop" in msg and not out.exists() and not (tmp_path / "s").exists()
    ok(*record_args(capdir, out, "--frames", "40", "--interference-loop", "--policy", "random"))
    assert "loop on" in ok("info", out)
    tapes = {t.frame: t for _, _, t in open_run_log(out).decoded([topics.TAPE])}
    assert tapes[FRAMES + 3].iq.tobytes() == tapes[3].iq.tobytes()


def test_start_and_absolute_calibration_are_recorded(capdir, tmp_path):
    out = tmp_path / "fs.mcap"
    ok(*record_args(capdir, out, "--frames", "4", "--interference-start", "0.002",
                    "--interference-full-scale", "-30"))  # fmt: skip
    md = open_run_log(out).info.extra["interference"]
    assert md["reference"] == "full-scale-dbw" and md["offset_db"] == -30.0
    assert md["start_s"] == 0.002 and md["full_scale_dbw"] == -30.0
    assert md["captures"][0]["origin_sample"] == 261 + round(0.002 * FS)
    assert "offset -30.00 dB (full-scale-dbw)" in ok("info", out)


def test_export_through_the_command(recorded, tmp_path):
    out = tmp_path / "sigmf"
    printed = ok("export", recorded, "--sigmf", out)
    assert f"exported {FRAMES} frames" in printed and "11 SigMF datasets" in printed
    metas = sorted(str(p) for p in out.glob("*.sigmf-meta"))
    assert len(metas) == 11
    sigmf.validate.main(tuple(metas))  # exits non-zero on any invalid file
    blocks = {b.frame: b for _, _, b in open_run_log(recorded).decoded([topics.iq(1)])}
    cubes = read_frames(out / "node-1-iq.sigmf-meta")
    assert sorted(cubes) == list(range(FRAMES))
    assert all(cubes[k].tobytes() == blocks[k].cube.tobytes() for k in blocks)
    tapes = {t.frame: t for _, _, t in open_run_log(recorded).decoded([topics.TAPE])}
    back = read_frames(out / "tape-ch2.sigmf-meta")
    assert all(back[k].tobytes() == tapes[k].iq[2].tobytes() for k in tapes)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    code, msg = run("export", recorded, "--sigmf", out)
    assert code == 2 and "already exists; pass --force" in msg
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    ok("export", recorded, "--sigmf", out, "--force")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # same bytes again
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_help_and_info_import_no_sigmf(recorded):
    names = ("sigmf", "jsonschema", "crn_hil.io.sigmf_files")
    for args in (["record", "--help"], ["simulate", "--help"], ["export", "--help"],
                 ["info", str(recorded)]):  # fmt: skip
        assert imported(args, names) == [], args


def test_info_escapes_what_a_capture_says(capdir, tmp_path):
    """A capture's free text reaches the terminal with its control characters shown."""
    meta = json.loads((capdir / "wide.sigmf-meta").read_text())
    meta["global"]["core:hw"] = "\x1b[2J\x1b[31mred"
    meta["global"]["core:description"] = "two\nlines \u202eevil"
    (tmp_path / "odd.sigmf-meta").write_text(json.dumps(meta))
    (tmp_path / "odd.sigmf-data").symlink_to(capdir / "wide.sigmf-data")
    out = tmp_path / "odd.mcap"
    ok("record", "--inproc", "--scenario", capdir / "small.toml", "--frames", "2", "--out", out,
       "--interference", tmp_path / "odd.sigmf-meta", "--quiet")  # fmt: skip
    printed = ok("info", out)
    assert "hw: \\x1b[2J\\x1b[31mred" in printed
    assert "description: two\\nlines \\u202eevil" in printed
    assert "\x1b" not in printed and "\u202e" not in printed
