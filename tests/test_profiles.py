"""Scenario profiles: a bare name is a shipped profile, a path is a path, and a file in the
current directory never silently takes a profile's place."""

from pathlib import Path

import pytest
from click.testing import CliRunner

from crn_hil.cli.main import cli
from crn_hil.errors import ScenarioError
from crn_hil.scenario_files import (
    load_scenario,
    profile_shadows,
    resolve_scenario_path,
    shipped_profiles,
)

OTHER = "[run]\nframes = 7\n"


def test_every_profile_of_recorders_ships_with_the_package():
    profiles = shipped_profiles()
    here = sorted(p.stem for p in (Path(__file__).parent.parent / "recorders").glob("*.toml"))
    assert list(profiles) == here and {"paper", "quick", "no-ordering"} <= set(profiles)
    for name, path in profiles.items():
        assert path.is_file() and path.name == f"{name}.toml"


@pytest.fixture
def elsewhere(tmp_path, monkeypatch):
    """A current directory holding files a bare ``paper`` could be taken for."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "recorders").mkdir()
    (tmp_path / "recorders" / "paper.toml").write_text(OTHER)
    (tmp_path / "paper").write_text(OTHER)
    (tmp_path / "paper.toml").write_text(OTHER)
    return tmp_path


def test_a_bare_name_is_the_shipped_profile_whatever_the_directory_holds(elsewhere):
    assert resolve_scenario_path("paper") == shipped_profiles()["paper"]
    assert load_scenario("paper").run.frames == 700
    assert sorted(str(p) for p in profile_shadows("paper")) == [
        "paper",
        "paper.toml",
        "recorders/paper.toml",
    ]


@pytest.mark.parametrize("spec", ["paper.toml", "./paper", "recorders/paper.toml"])
def test_a_path_is_the_file(elsewhere, spec):
    assert load_scenario(spec).run.frames == 7
    assert profile_shadows(spec) == []


def test_an_identical_copy_is_no_shadow(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "quick.toml").write_bytes(shipped_profiles()["quick"].read_bytes())
    (tmp_path / "paper.toml").write_text(OTHER)
    assert profile_shadows("quick") == []
    assert [str(p) for p in profile_shadows("paper")] == ["paper.toml"]


def test_a_bare_name_that_is_no_profile_may_be_a_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine").write_text(OTHER)
    assert load_scenario("mine").run.frames == 7
    listed = ", ".join(shipped_profiles())
    with pytest.raises(ScenarioError, match=f"profiles: {listed}$"):
        load_scenario("theirs")


def test_cli_says_which_was_used(elsewhere):
    res = CliRunner().invoke(cli, ["scenario", "--scenario", "paper"])
    assert res.exit_code == 0, res.output
    assert "frames = 700" in res.stdout
    notes = [ln for ln in res.stderr.splitlines() if ln.startswith("note:")]
    assert len(notes) == 3
    assert all(str(shipped_profiles()["paper"]) in n for n in notes)
    assert any("pass --scenario ./recorders/paper.toml" in n for n in notes)
    res = CliRunner().invoke(cli, ["scenario", "--scenario", "./recorders/paper.toml"])
    assert res.exit_code == 0 and "frames = 7" in res.stdout and res.stderr == ""
