"""A captured tape in the distributed run and in a report recipe: the emulator process
rebuilds the tape from the run info's capture record and gives the in-process bytes; a
recipe records every trial from the capture and replays on it."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from sigmf_captures import (
    FS,
    LEVELS_DB,
    band_centre,
    band_noise,
    capture_dir,
    capture_samples,
    small_scenario,
)
from sigmf_captures import write_sigmf as write_capture

from crn_hil.app.interference import open_interference, trial_source
from crn_hil.app.recipe import run_recipe
from crn_hil.cli.main import cli
from crn_hil.errors import CaptureError
from crn_hil.io.log.diff import first_difference
from crn_hil.io.log.reader import open_run_log
from crn_hil.io.sigmf_files.interference import source_from_metadata
from crn_hil.rf.capture_spec import CaptureSpec
from crn_hil.rf.geometry import make_geometry
from crn_hil.study.report_recipe import RecipeError, load_recipe

FRAMES = 12


@pytest.fixture(scope="module")
def capdir(tmp_path_factory) -> Path:
    return capture_dir(tmp_path_factory.mktemp("buscap"), FRAMES, 2)


@pytest.mark.zenoh
@pytest.mark.parametrize("policy", ["oracle", "c-etp"])
def test_distributed_record_on_a_capture_is_the_inprocess_record(capdir, tmp_path, policy):
    args = ["record", "--scenario", capdir / "small.toml", "--policy", policy, "--seed", "3",
            "--interference", capdir / "wide.sigmf-meta", "--quiet"]  # fmt: skip
    for mode in ("distributed", "inproc"):
        extra = ["--inproc"] if mode == "inproc" else []
        out, summary = tmp_path / f"{mode}.mcap", tmp_path / f"{mode}.json"
        res = CliRunner().invoke(
            cli, [str(a) for a in [*args, *extra, "--out", out, "--summary-json", summary]]
        )
        assert res.exit_code == 0, res.output
    assert first_difference(tmp_path / "inproc.mcap", tmp_path / "distributed.mcap") is None
    assert (tmp_path / "inproc.json").read_bytes() == (tmp_path / "distributed.json").read_bytes()
    dist = open_run_log(tmp_path / "distributed.mcap").info
    assert dist.mode == "distributed"
    inproc = open_run_log(tmp_path / "inproc.mcap").info
    assert dist.extra["interference"] == inproc.extra["interference"]


def _record(capdir: Path, seed: int = 3):
    s = small_scenario(FRAMES)
    opened = open_interference(CaptureSpec((str(capdir / "wide.sigmf-meta"),)), s)
    return s, trial_source(opened, s, seed)


def test_the_emulator_rebuilds_the_planned_tape_and_refuses_another_capture(capdir, tmp_path):
    s, (planned, md) = _record(capdir)
    rebuilt = source_from_metadata(json.loads(json.dumps(md)), s, make_geometry(s, 3))
    assert rebuilt.offset_db == planned.offset_db
    assert all(
        rebuilt.frame(k).iq.tobytes() == planned.frame(k).iq.tobytes()
        and rebuilt.frame(k).scale.tobytes() == planned.frame(k).scale.tobytes()
        for k in range(FRAMES)
    )
    # the same path, another capture behind it
    z = band_noise(s, FS, band_centre(s), capture_samples(s, FRAMES), LEVELS_DB, 9)
    other = write_capture(tmp_path / "wide", z, FS, band_centre(s))
    with pytest.raises(CaptureError, match="is not the capture the run was planned with"):
        source_from_metadata(dict(md, sources=[str(other)]), s, make_geometry(s, 3))
    # another scenario (longer frames): the capture holds other frames than planned
    longer = dataclasses.replace(s, radar=dataclasses.replace(s.radar, frame_pulses=16))
    with pytest.raises(CaptureError, match="differently from the run's plan"):
        source_from_metadata(md, longer.with_frames(4), make_geometry(s, 3))


def test_a_recipe_records_its_trials_from_the_capture(capdir, tmp_path):
    recipe_path = tmp_path / "recipe.toml"
    recipe_path.write_text(
        f'scenario = "{capdir / "small.toml"}"\npolicies = ["oracle", "random"]\ntrials = 2\n'
        f'recordings = "runs"\nworkers = 1\ninterference = "{capdir / "wide.sigmf-meta"}"\n'
    )
    ran = run_recipe(load_recipe(recipe_path), tmp_path / "out", quiet=True, workers=1)
    assert ran.recorded == 2
    offsets = set()
    for t in range(2):
        info = open_run_log(tmp_path / "runs" / f"trial-{t:03d}.mcap").info
        md = info.extra["interference"]
        assert md["captures"][0]["sha512_checked"] is True and md["capture_frames"] == FRAMES
        offsets.add(md["offset_db"])
    assert len(offsets) == 2
    (_, doc), *_ = ran.docs
    assert [r["policy"] for r in doc["runs"]] == ["oracle", "random"] * 2
    assert doc["study"]["interference"]["captures"] == [str(capdir / "wide.sigmf-meta")]
    # reused as they are; a recording of other interference is refused
    again = run_recipe(load_recipe(recipe_path), tmp_path / "out2", quiet=True, workers=1)
    assert again.recorded == 0 and again.docs[0][1]["runs"] == doc["runs"]
    recipe_path.write_text(recipe_path.read_text().replace("interference = ", "# "))
    with pytest.raises(RecipeError, match="its interference is not the recipe's"):
        run_recipe(load_recipe(recipe_path), tmp_path / "out3", quiet=True, workers=1)


@pytest.mark.zenoh
@pytest.mark.slow
def test_role_commands_started_by_hand_take_the_capture(capdir, tmp_path):
    """``crn-hil recorder --interference ...`` puts the capture in the run info; the
    emulator, started as its own command, builds the same tape: the in-process bytes."""
    import subprocess
    import sys

    from crn_hil.io.bus.transport import free_port

    hub = f"tcp/127.0.0.1:{free_port()}"
    cap = ["--interference", str(capdir / "wide.sigmf-meta")]
    scen = ["--scenario", str(capdir / "small.toml"), "--policy", "c-etc", "--seed", "3"]
    inproc = tmp_path / "inproc.mcap"
    res = CliRunner().invoke(cli, ["record", "--inproc", *scen, *cap, "--out", str(inproc),
                                   "--quiet"])  # fmt: skip
    assert res.exit_code == 0, res.output
    conn = ["--connect", hub, "--run", "cap"]
    roles = [["hub", "--listen", hub],
             ["recorder", *conn, *scen, *cap, "--out", str(tmp_path / "hand.mcap")],
             ["emulator", *conn], *(["node", "--id", str(m), *conn] for m in range(3)),
             ["coordinator", *conn]]  # fmt: skip
    procs = []
    try:
        for args in roles:
            with open(tmp_path / f"{args[0]}-{len(procs)}.log", "wb") as log:
                procs.append(subprocess.Popen([sys.executable, "-m", "crn_hil.cli", *args],
                                              stdout=log, stderr=subprocess.STDOUT))  # fmt: skip
        assert procs[1].wait(timeout=240) == 0, (tmp_path / "recorder-1.log").read_text()
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
    assert first_difference(inproc, tmp_path / "hand.mcap") is None
    md = open_run_log(tmp_path / "hand.mcap").info.extra["interference"]
    assert md == open_run_log(inproc).info.extra["interference"]


def test_a_capture_spec_travels_as_plain_data():
    """What a job carries to a worker process (``to_dict``) gives the spec back."""
    spec = CaptureSpec(("/data/a.sigmf-meta", "/data/b.sigmf-meta"), True, 1.5, -12.0)
    assert CaptureSpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec
    assert CaptureSpec.from_dict(CaptureSpec(("/x.sigmf-meta",)).to_dict()).full_scale_dbw is None
