import json

from click.testing import CliRunner

from crn_hil.cli.main import cli


def test_simulate_writes_summary(tmp_path):
    out = tmp_path / "s.json"
    res = CliRunner().invoke(
        cli,
        [
            "simulate",
            "--scenario",
            "quick",
            "--frames",
            "15",
            "--policy",
            "random",
            "--quiet",
            "--summary-json",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "random" in res.output
    assert json.loads(out.read_text())["runs"][0]["frames"] == 15


def test_bad_inputs_are_one_line_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[network]\nnodes = 40\n")
    cases = [
        ["simulate", "--policy", "nope", "--frames", "2"],
        ["simulate", "--scenario", str(bad)],
        ["simulate", "--scenario", str(tmp_path / "missing.toml")],
        ["simulate", "--param", "garbage", "--frames", "2"],
    ]
    for args in cases:
        res = CliRunner().invoke(cli, args)
        assert res.exit_code == 2, (args, res.output)
        assert res.output.startswith("error: ") and res.output.count("\n") == 1, res.output
        assert "Traceback" not in res.output


def test_replay_and_simulate_list_workers_in_their_help():
    for command in ("replay", "simulate"):
        res = CliRunner().invoke(cli, [command, "--help"])
        assert res.exit_code == 0 and "--workers" in res.output, res.output
        assert "one per CPU" in " ".join(res.output.split())
