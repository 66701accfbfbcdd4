"""The processes of one ``crn-hil record`` run: started together, watched, stopped together.

Each child is forked by a multiprocessing forkserver (a freshly exec'd server that preloads
the modules and never opens a Zenoh session) or exec'd as ``python -m crn_hil.cli <role>
...``, and holds one end of a lifeline (``crn_hil.io.bus.lifeline``) to this process: it
ends within a second of this process's death, and this process learns its exit status
from the lifeline, not from the forkserver (whose reports are lost if it is killed).

When the run fails, ``Failure`` names the process at fault: one that was killed; else
one that another process reported as gone or silent while it was still running (a frozen
emulator or coordinator); else the first to fail. The children's logs are kept.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from crn_hil.errors import TransportError
from crn_hil.files import part_path
from crn_hil.io.bus.lifeline import INTERRUPTED, Lifeline

if TYPE_CHECKING:  # the roles (NumPy, Zenoh, the actors) load in the forkserver, not here
    from crn_hil.io.bus.roles import RoleCall

GRACE_S = 10.0  # SIGTERM -> SIGKILL: time for the recorder to finish its file
STATUS_WAIT_S = 1.0  # a child gone without a status: how long its exit code may take
START_METHODS = ("forkserver", "subprocess")
_PRELOAD = ["crn_hil.io.bus.roles"]  # every role and what it imports
_mp_context = None
_stop_registered = False


def _forkserver():
    """The multiprocessing forkserver, its modules preloaded once (numpy, scipy, zenoh,
    crn_hil: seconds of imports per process otherwise). The server is a fresh exec'd
    process that never opens a Zenoh session, so forking from it is safe (a session opened
    before fork() hangs the child)."""
    global _mp_context
    if _mp_context is None:
        import multiprocessing

        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(_PRELOAD)
        _mp_context = ctx
    return _mp_context


@contextlib.contextmanager
def _without_main_module():
    """Hide ``__main__``'s path while a child starts: multiprocessing would otherwise re-run
    the parent's script (``crn-hil``, pytest, a benchmark) in every child."""
    main = sys.modules.get("__main__")
    saved = main.__dict__.pop("__file__", None) if main is not None else None
    spec = getattr(main, "__spec__", None)
    if main is not None:
        main.__spec__ = None
    try:
        yield
    finally:
        if main is not None:
            main.__spec__ = spec
            if saved is not None:
                main.__file__ = saved


def forkserver_running() -> None:
    """Start the forkserver if it is not running; it is stopped when this process exits."""
    global _stop_registered
    _forkserver()
    from multiprocessing import forkserver

    with _without_main_module():
        forkserver.ensure_running()
    if not _stop_registered:
        atexit.register(forkserver_stopped)
        _stop_registered = True


def forkserver_stopped() -> None:
    """Stop the forkserver and wait for its end, so that a command leaves no process behind
    (the server would outlive it until it noticed its parent had gone)."""
    from multiprocessing import forkserver

    server = forkserver._forkserver
    if getattr(server, "_forkserver_pid", None) is None:
        return
    try:
        server._stop()  # CPython's own stop (closes the server's pipe, waits for it)
    except OSError:  # already gone and reaped: forget it, as the stop would have
        server._forkserver_pid = server._forkserver_alive_fd = None
        server._forkserver_address = None


def _child_main(call: RoleCall, log: str, lifeline) -> None:
    """Forkserver child: output to ``log``, run one role on its lifeline (a socket, passed
    by the server as a file descriptor), exit with its status."""
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    from crn_hil.io.bus.roles import run_as_process  # preloaded by the server

    call = dataclasses.replace(call, kwargs=call.kwargs | {"lifeline": lifeline.detach()})
    try:
        code = run_as_process(call)
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
    sys.exit(code)


class _ForkedProc:
    """The subset of ``subprocess.Popen`` the group uses, for a forkserver child."""

    def __init__(self, process):
        self._p = process
        self.pid = process.pid

    def poll(self) -> int | None:
        return self._p.exitcode

    def send_signal(self, sig: int) -> None:
        os.kill(self.pid, sig)

    def wait(self, timeout_s: float) -> None:
        """Until the forkserver has reaped the child and reported its exit code."""
        self._p.join(timeout_s)


@dataclass
class Child:
    role: str
    proc: subprocess.Popen | _ForkedProc
    log: Path
    life: Lifeline

    @property
    def name(self) -> str:
        """The role as the messages say it: ``coordinator``, ``node 1``, ``recorder``."""
        return {"cc": "coordinator"}.get(self.role, self.role.replace("/", " "))

    def poll(self) -> int | None:
        """The exit status once the child is gone (its lifeline closed), else None: its own
        report if it made one, else the status its parent saw (negative: a signal)."""
        if not self.life.poll():
            return None
        code = self.proc.poll()  # also reaps a subprocess child
        if self.life.status is not None:
            return int(self.life.status["code"])
        if code is None and time.monotonic() - (self.life.gone_at or 0.0) < STATUS_WAIT_S:
            return None  # gone, not yet reaped
        return -signal.SIGKILL if code is None else code

    def last_lines(self, n: int = 1) -> list[str]:
        try:
            lines = [ln for ln in self.log.read_text(errors="replace").splitlines() if ln.strip()]
        except OSError:
            return []
        errs = [ln for ln in lines if ln.startswith("error:")]
        return [ln.strip() for ln in (errs or lines)[-n:]]

    def how_it_ended(self) -> str:
        code = self.poll()
        if self.life.status is not None:
            return f"exited with code {code}"
        if code is not None and code < 0:
            return f"was killed by signal {-code} ({signal.Signals(-code).name})"
        return f"ended without a status (exit code {code})"


class ProcessGroup:
    """Children forked by the server or started with subprocess; ``close()`` terminates,
    then kills, every one."""

    def __init__(self, workdir: Path, start: str = "forkserver"):
        if start not in START_METHODS:
            raise TransportError(f"start method {start!r}: use one of {', '.join(START_METHODS)}")
        self.workdir = workdir
        self.start = start
        self.children: list[Child] = []
        atexit.register(self.close)

    def spawn(self, role: str, call: RoleCall) -> Child:
        """Start ``call`` as the process ``role`` (forked by the server, or exec'd as
        ``python -m crn_hil.cli <role> ...``), with its lifeline."""
        log = self.workdir / f"{role.replace('/', '-')}.log"
        life = Lifeline()
        try:
            proc = self._start(call, log, life)
        except BaseException:
            life.close()
            raise
        life.handed_over()
        child = Child(role, proc, log, life)
        self.children.append(child)
        return child

    def _start(self, call: RoleCall, log: Path, life: Lifeline):
        if self.start == "forkserver":
            p = _forkserver().Process(
                target=_child_main,
                args=(call, str(log), life.theirs),  # the socket goes over as a descriptor
                name=f"crn-hil {call.role}",
                daemon=False,
            )
            with _without_main_module():
                p.start()
            return _ForkedProc(p)
        call = dataclasses.replace(call, kwargs=call.kwargs | {"lifeline": life.child_fd()})
        with open(log, "wb") as fp:
            os.fchmod(fp.fileno(), 0o600)
            return subprocess.Popen(
                [sys.executable, "-m", "crn_hil.cli", *call.argv()],
                stdin=subprocess.DEVNULL,
                stdout=fp,
                stderr=subprocess.STDOUT,
                close_fds=True,
                pass_fds=(life.child_fd(),),
            )

    def alive(self) -> list[Child]:
        return [c for c in self.children if c.poll() is None]

    def signal_all(self, sig: int) -> None:
        for c in self.alive():
            with contextlib.suppress(ProcessLookupError):
                c.proc.send_signal(sig)

    def wait(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while self.alive() and time.monotonic() < deadline:
            time.sleep(0.02)
        return not self.alive()

    def close(self) -> None:
        atexit.unregister(self.close)
        if self.alive():
            self.signal_all(signal.SIGTERM)
            self.signal_all(signal.SIGCONT)  # a stopped (frozen) child handles SIGTERM only then
            if not self.wait(GRACE_S):
                self.signal_all(signal.SIGKILL)
                self.wait(GRACE_S)
        for c in self.children:
            c.life.close()
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.proc.wait(STATUS_WAIT_S)  # gone already: reaped (the forkserver's by it)

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class Failure:
    """Why a run stopped: found when a process other than a node fails (at monotonic time
    ``t_stop``, with ``running`` the roles still running then), read after the group is
    closed (every child has reported)."""

    children: list[Child]
    t_stop: float
    running: set[str]

    def culprit(self) -> tuple[Child, Child | None]:
        """(the process at fault, the one that reported it, if another)."""
        by_role = {c.role: c for c in self.children}
        workers = [c for c in self.children if not c.role.startswith("node/")]
        killed = [c for c in workers if c.role not in self.running and c.life.status is None]
        if killed:
            return min(killed, key=lambda c: c.life.gone_at or 0.0), None
        reports = sorted(
            (st["t"], c)
            for c in self.children
            if (st := c.life.status) is not None
            and st["code"] not in (0, INTERRUPTED)
            and isinstance(st.get("t"), float)
            and st["t"] <= self.t_stop  # failures our stopping caused come later
        )  # fmt: skip
        for _, c in reports:
            blamed = by_role.get(c.life.status.get("blame") or "")
            if blamed is not None and blamed.role in self.running:
                return blamed, c  # gone silent (frozen, cut off) while still running
        first = [c for _, c in reports if not c.role.startswith("node/")]
        failed = [c for c in workers if c.poll() not in (0, INTERRUPTED, None)]
        return (first or failed or workers)[0], None

    def message(self, frames: int, kept: Path | None, out: Path) -> str:
        """The one-line error: who failed, how, what it said; the state of ``out``."""
        culprit, reporter = self.culprit()
        if reporter is not None:
            said = (reporter.life.status or {}).get("error", "").removeprefix(f"{reporter.name}: ")
            what = f"stopped responding after {frames} frames ({reporter.name}: {said})"
        else:
            said = (culprit.life.status or {}).get("error") or " ".join(culprit.last_lines())
            what = f"{culprit.how_it_ended()} after {frames} frames" + (f": {said}" if said else "")
        cut = culprit.role == "recorder" and culprit.life.status is None
        if part_path(out).exists():  # a run that failed keeps its .part name (the writer's rule)
            out = part_path(out)
        file = f"it was cut: crn-hil info {out} --recover FIXED.mcap" if cut else "it is complete"
        logs = "" if kept is None else f"; the logs are kept in {kept} (see {culprit.log.name})"
        return (
            f"the {culprit.name} process (pid {culprit.proc.pid}) {what}; the whole run was "
            f"stopped; {out} holds the frames written so far ({file}){logs}"
        )


def keep_logs(workdir: Path, run_id: str) -> Path | None:
    """Copy the children's logs out of ``workdir`` (which is about to go, with the run's
    secret) into a new private directory; None if there are none."""
    logs = sorted(workdir.glob("*.log"))
    if not logs:
        return None
    kept = Path(tempfile.mkdtemp(prefix=f"crn-hil-logs-{run_id}-"))
    for log in logs:
        shutil.copyfile(log, kept / log.name)
    return kept
