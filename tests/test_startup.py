"""Start-up: the CLI imports what a command uses. ``crn-hil --help`` and the light commands'
help import none of the heavy libraries, a replay none it does not run, and the lazily
loaded command list says what the commands themselves say.

Each check runs in a fresh interpreter and reads its ``sys.modules``: what is imported, not
how long it takes (the timings are in benchmarks/bench_startup.py)."""

from __future__ import annotations

import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

import crn_hil.cli
from crn_hil.cli.main import COMMANDS, Group, cli, load_command

HEAVY = ("zenoh", "mcap", "matplotlib", "scipy", "filterpy", "numpy", "foxglove", "tqdm", "dask",
         "distributed")  # fmt: skip

# runs the CLI in this interpreter, then prints which of the named modules it imported
_PROBE = """
import json, sys
names, args, status = json.loads(sys.argv[1]), json.loads(sys.argv[2]), int(sys.argv[3])
if args is not None:
    from crn_hil.cli.main import cli
    try:
        cli(args, prog_name="crn-hil")
    except SystemExit as exc:
        if (exc.code or 0) != status:
            raise
else:
    import crn_hil.cli.main
print(json.dumps(sorted(n for n in names if n in sys.modules)))
"""


def imported(args: list[str] | None, names=HEAVY, status: int = 0) -> list[str]:
    """Which of ``names`` a fresh interpreter has imported after ``crn-hil ARGS`` ended with
    exit status ``status`` (after only ``import crn_hil.cli.main`` if ``args`` is None)."""
    run = subprocess.run(
        [sys.executable, "-c", _PROBE, json.dumps(list(names)), json.dumps(args), str(status)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout.splitlines()[-1])


def test_importing_the_cli_imports_no_heavy_library():
    assert imported(None) == []


@pytest.mark.parametrize(
    "args",
    [["--help"], ["--version"], ["replay", "--help"], ["simulate", "--help"],
     ["report", "--help"], ["info", "--help"], ["scenario", "--help"]],
    ids=" ".join,
)  # fmt: skip
def test_help_imports_no_heavy_library(args):
    assert imported(args) == []


def test_a_replay_imports_neither_plots_nor_the_bus_nor_foxglove(tmp_path):
    rec = tmp_path / "r.mcap"
    res = CliRunner().invoke(cli, ["record", "--inproc", "--scenario", "quick", "--frames", "3",
                                   "--out", str(rec), "--quiet"])  # fmt: skip
    assert res.exit_code == 0, res.output
    names = ("matplotlib", "zenoh", "foxglove", "crn_hil.io.bus", "crn_hil.study.plots")
    assert imported(["replay", str(rec), "--quiet"], names) == []
    # the probe sees imports: the same replay writing a log with views does take foxglove
    out = tmp_path / "out.mcap"
    assert imported(["replay", str(rec), "--quiet", "--out", str(out), "--views"], names) == [
        "foxglove"
    ]


def test_a_study_without_scheduler_imports_no_dask(tmp_path):
    study = tmp_path / "s.toml"
    study.write_text('scenario = "quick"\npolicies = ["random"]\ntrials = 1\nframes = 3\n')
    names = ("dask", "distributed", "crn_hil.app.cluster")
    assert imported(["simulate", "--study", str(study), "--quiet"], names) == []
    # the probe sees imports: with --scheduler the adapter and Dask are loaded (the
    # address is refused before anything connects)
    bad = ["simulate", "--study", str(study), "--scheduler", "nowhere"]
    assert imported(bad, names, status=2) == ["crn_hil.app.cluster", "dask", "distributed"]


def _command_modules() -> dict[str, click.Command]:
    """Every click command defined at the top level of a crn_hil.cli module, by name."""
    found = {}
    for mod in pkgutil.iter_modules(crn_hil.cli.__path__):
        if mod.name in ("main", "__main__"):
            continue
        module = __import__(f"crn_hil.cli.{mod.name}", fromlist=["_"])
        for value in vars(module).values():
            if isinstance(value, click.Command) and value.callback.__module__ == module.__name__:
                found[value.name] = value
    return found


def test_the_command_table_lists_every_command_and_its_own_help():
    commands = _command_modules()
    assert sorted(commands) == sorted(COMMANDS)
    for name, (entry, summary) in COMMANDS.items():
        cmd = load_command(entry)
        assert cmd is commands[name]
        assert cmd.get_short_help_str(limit=1000) == summary, name


def test_help_lists_the_commands_as_an_eager_group_would():
    lazy = Group(name="crn-hil", help=cli.help, params=cli.params)  # nothing loaded yet
    eager = click.Group(name="crn-hil", help=cli.help, params=cli.params)
    for entry, _ in COMMANDS.values():
        eager.add_command(load_command(entry))
    shown = CliRunner().invoke(lazy, ["--help"], prog_name="crn-hil")
    assert lazy.commands == {}  # listing them imported none
    expected = CliRunner().invoke(eager, ["--help"], prog_name="crn-hil")
    assert shown.exit_code == expected.exit_code == 0
    assert shown.output == expected.output
    assert "simulate" in shown.output and "Run trials" in shown.output


def test_an_unknown_command_is_still_clicks_usage_error():
    res = CliRunner().invoke(cli, ["nosuch"])
    assert res.exit_code == 2
    assert "No such command 'nosuch'" in res.output


def test_the_table_names_modules_of_the_cli():
    here = Path(crn_hil.cli.__file__).parent
    for entry, _ in COMMANDS.values():
        module = entry.partition(":")[0]
        assert module.startswith("crn_hil.cli.")
        assert (here / f"{module.rsplit('.', 1)[1]}.py").is_file(), entry
