"""A child process's lifeline to ``crn-hil record``: a Unix socket pair, one end each.

Whichever end closes first tells the other side, whatever killed its owner:

* **The parent is gone** (any signal, SIGKILL included): the child reads end-of-file, sends
  itself SIGTERM, so the role finishes up (the recorder finishes its file), and if it is
  still alive ``ORPHAN_GRACE_S`` later it exits at once. The child's parent pid is not
  involved: a forkserver child's parent is the forkserver, not ``crn-hil record``.
* **The child ends**: just before it exits it writes its status as one JSON line (exit
  code, and for a failure when it happened, the error and the process it blames); the
  parent reads the line, or end-of-file alone if the child was killed. This holds whether
  or not the forkserver that forked the child is still there (its exit codes are not).

The parent's end is ``Lifeline``; the child's is ``held(fd)`` around the role's work.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import threading
import time
from collections.abc import Iterator
from typing import Any

from crn_hil.errors import CrnHilError

# parent gone -> SIGTERM to itself; then this long to finish up. The recorder, at a lowered
# priority while every other process also shuts down on 2 cores, once took longer than
# 0.8 s to write its file's summary and rename it (a SIGKILLed record then left only the
# .part); 3 s leaves it room, and a role that is done exits at once anyway.
ORPHAN_GRACE_S = 3.0
EXIT_ORPHANED = 137  # the status of a child that did not finish up within the grace
MAX_STATUS_BYTES = 1 << 16
INTERRUPTED = 130


def exit_code(exc: BaseException | None) -> int:
    """The status a process exits with after ``exc`` (as ``run_as_process`` and the CLI)."""
    if exc is None:
        return 0
    if isinstance(exc, KeyboardInterrupt):
        return INTERRUPTED
    if isinstance(exc, CrnHilError):
        return 2
    if isinstance(exc, SystemExit):
        return exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    return 1


def _status(exc: BaseException | None) -> dict[str, Any]:
    code = exit_code(exc)
    if code in (0, INTERRUPTED):
        return {"code": code}
    error = str(exc) if isinstance(exc, CrnHilError) else f"{type(exc).__name__}: {exc}"
    # CLOCK_MONOTONIC is one clock for every process of the machine: the parent compares
    # these times to tell which failure came first
    return {
        "code": code,
        "t": time.monotonic(),
        "error": error,
        "blame": getattr(exc, "role", None),
    }


class _ChildEnd:
    def __init__(self, fd: int):
        self.sock = socket.socket(fileno=fd)
        self.exiting = False
        threading.Thread(target=self._watch, name="lifeline", daemon=True).start()

    def _watch(self) -> None:
        with contextlib.suppress(OSError):
            while self.sock.recv(64):  # the parent never writes; end-of-file = it is gone
                pass
        if self.exiting:
            return
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(ORPHAN_GRACE_S)
        os._exit(EXIT_ORPHANED)

    def report(self, status: dict[str, Any]) -> None:
        self.exiting = True
        with contextlib.suppress(OSError):  # the parent may be gone: nobody to tell
            self.sock.sendall(json.dumps(status).encode() + b"\n")


@contextlib.contextmanager
def held(fd: int | None) -> Iterator[None]:
    """Run the body on the lifeline ``fd`` (the child's end; nothing if None): the process
    ends soon after the parent does, and the parent learns how the body ended."""
    if fd is None:
        yield
        return
    end = _ChildEnd(fd)
    try:
        yield
    except BaseException as exc:
        end.report(_status(exc))
        raise
    end.report(_status(None))


class Lifeline:
    """The parent's end of one child's lifeline."""

    def __init__(self):
        self.mine, self.theirs = socket.socketpair()
        self.mine.setblocking(False)
        self._buf = b""
        self.gone = False
        self.gone_at: float | None = None  # monotonic time the child's end closed
        self.status: dict[str, Any] | None = None  # None: the child ended without a word

    def child_fd(self) -> int:
        return self.theirs.fileno()

    def handed_over(self) -> None:
        """The child holds its end now: close this process's copy, so that only the child's
        exit closes it."""
        self.theirs.close()

    def poll(self) -> bool:
        """True once the child's end is closed (the child is gone)."""
        while not self.gone:
            try:
                data = self.mine.recv(65536)
            except BlockingIOError:
                break
            except OSError:
                data = b""
            if data:
                self._buf = (self._buf + data)[:MAX_STATUS_BYTES]
                continue
            self.gone, self.gone_at = True, time.monotonic()
            self.status = _parse(self._buf)
        return self.gone

    def close(self) -> None:
        self.mine.close()
        self.theirs.close()


def _parse(buf: bytes) -> dict[str, Any] | None:
    try:
        status = json.loads(buf.split(b"\n", 1)[0])
    except ValueError:
        return None
    return status if isinstance(status, dict) and type(status.get("code")) is int else None
