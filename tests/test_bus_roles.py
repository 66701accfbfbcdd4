"""The bus roles: a RoleCall's command line means the same call as the RoleCall itself, a
role run as a process reports errors as the CLI does, and nothing outside the CLI imports it."""

import ast
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

import crn_hil
from crn_hil.cli.main import cli
from crn_hil.io.bus import roles
from crn_hil.io.bus.roles import BusConf, RoleCall, run_as_process
from crn_hil.io.bus.security import Credentials, Tls

CONF = BusConf("tcp/127.0.0.1:7999", None, 12.5, "tcp/127.0.0.1:0")

# every keyword of every role given a value other than its default
CALLS = [
    RoleCall("node", CONF, {"run_id": "r1", "node_id": 3, "replay": "in.mcap",
                            "lifeline": 7}),
    RoleCall("emulator", CONF, {"run_id": "r1", "replay": "in.mcap", "frame_timeout_s": 2.5,
                                "lifeline": 7}),
    RoleCall("coordinator", CONF, {"run_id": "r1", "replay": "in.mcap", "frame_timeout_s": 2.5,
                                   "startup_timeout_s": 7.0, "realtime": True,
                                   "wait_for": ("hub", "extra"), "lifeline": 7}),
    RoleCall("recorder", BusConf(None, "tls/127.0.0.1:7998", 3.0, None, Credentials(
        Path("auth"), Tls(Path("ca.pem"), Path("me.pem"), Path("me.key")))), {
        "info": Path("info.json"), "out": Path("out.mcap"), "force": True, "chunk_size": 4096,
        "compression": "lz4", "views_on": False, "serve_port": 8765, "nice": 4,
        "replay": "in.mcap", "lifeline": 7}),
]  # fmt: skip


@pytest.mark.parametrize("call", CALLS, ids=lambda c: c.role)
def test_argv_is_the_same_call(call, tmp_path, monkeypatch):
    """The command line ``argv()`` spells makes the click command call the role function
    with exactly the RoleCall's conf and keywords (so both start methods run the same)."""
    monkeypatch.chdir(tmp_path)
    for name in ("in.mcap", "info.json"):  # the options check that these files exist
        (tmp_path / name).write_bytes(b"")
    seen = {}

    def capture(conf, **kwargs):
        seen["conf"], seen["kwargs"] = conf, kwargs

    monkeypatch.setattr(roles, f"{call.role}_main", capture)
    monkeypatch.setattr(roles, "sigterm_as_interrupt", lambda: None)
    res = CliRunner().invoke(cli, call.argv(), catch_exceptions=False)
    assert res.exit_code == 0, res.output
    seen["kwargs"].pop("echo", None)
    assert seen["conf"] == call.conf
    assert seen["kwargs"] == call.kwargs


def test_defaults_leave_options_out():
    call = RoleCall("node", BusConf("tcp/127.0.0.1:1"), {"node_id": 0, "run_id": "r",
                                                          "replay": None})  # fmt: skip
    assert call.argv() == ["node", "--id", "0", "--run", "r", "--connect", "tcp/127.0.0.1:1",
                           "--connect-timeout", "10.0"]  # fmt: skip


def test_run_as_process_reports_an_error_line(capsys):
    old = signal.getsignal(signal.SIGTERM)
    try:
        code = run_as_process(RoleCall("node", BusConf(), {"run_id": "r", "node_id": 0}))
    finally:
        signal.signal(signal.SIGTERM, old)
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: give --connect ENDPOINT (the hub) or --listen ENDPOINT (be the hub)"]


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


@pytest.mark.parametrize("role", ["node", "coordinator", "emulator", "recorder", "hub"])
def test_role_help_imports_no_roles(role):
    """``crn-hil <role> --help`` parses its options without importing the roles, Zenoh or
    NumPy (the roles are imported when the command runs)."""
    code = (
        "import sys\n"
        "from crn_hil.cli.bus_processes import bus_group\n"
        f"bus_group().main([{role!r}, '--help'], standalone_mode=False)\n"
        "heavy = [m for m in ('zenoh', 'numpy', 'crn_hil.io.bus.roles') if m in sys.modules]\n"
        "print('HEAVY', heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "HEAVY []" in out.stdout


def test_only_the_cli_imports_the_cli():
    root = Path(crn_hil.__file__).parent
    offenders = [
        str(p.relative_to(root))
        for p in root.rglob("*.py")
        if p.parent.name != "cli" and any(m.startswith("crn_hil.cli") for m in _imports(p))
    ]
    assert offenders == []
