"""Files in and out: inputs only from regular files, outputs written whole or not at all.

Every output of a command (a recording, a summary, a recovered file, a report file) is
written under a temporary name in its own directory and renamed onto its name when it is
complete, so a reader never sees half a file and a run that fails leaves whatever was there
before. A recording's temporary name is ``<name>.part`` (``part_path``): a killed recording
stays there, readable and recoverable (``crn-hil info NAME.part --recover OUT.mcap``).
Smaller outputs use a hidden random name that is removed on failure.

``check_outputs`` is the one check every command runs before it does any work: an output
that is an input (the same file, hard links included), an output named twice, an existing
output without ``force``, an output that is not a regular file, a missing or unwritable
directory are refused, each with a one-line ``RecordingError`` saying what to do.

Inputs are opened with ``open_regular``: a FIFO, a device or a directory is refused before
anything is read (a FIFO would block the reader forever).
"""

from __future__ import annotations

import contextlib
import os
import stat
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import IO

from crn_hil.errors import CrnHilError, RecordingError

PART_SUFFIX = ".part"


def part_path(path: str | Path) -> Path:
    """Where a recording is written until it is complete: ``<path>.part``."""
    p = Path(path)
    return p.with_name(p.name + PART_SUFFIX)


def final_path(path: str | Path) -> Path:
    """``path`` with its directory's symlinks resolved (a symlinked output is written where
    the link points, and the link is kept)."""
    p = Path(os.path.abspath(path))
    with contextlib.suppress(OSError):
        if p.is_symlink():
            return Path(os.path.realpath(p))
    return Path(os.path.realpath(p.parent)) / p.name


def open_regular(
    path: str | Path, what: str = "file", error: type[CrnHilError] = RecordingError
) -> IO[bytes]:
    """``path`` opened for binary reading if it is a regular file; ``error`` otherwise.

    Opened without blocking first, so a FIFO is refused instead of waiting for a writer."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise error(f"{what} {path} does not exist") from None
    except IsADirectoryError:
        raise error(f"{what} {path} is a directory, not a file") from None
    except OSError as exc:
        raise error(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    try:
        mode = os.fstat(fd).st_mode
        if stat.S_ISDIR(mode):
            raise error(f"{what} {path} is a directory, not a file")
        if not stat.S_ISREG(mode):
            raise error(f"{what} {path} is not a regular file (a pipe or a device); give a file")
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_regular(
    path: str | Path, limit: int, what: str = "file", error: type[CrnHilError] = RecordingError
) -> bytes:
    """The bytes of the regular file ``path``, refused if it is larger than ``limit``."""
    with open_regular(path, what, error) as f:
        data = f.read(limit + 1)
    if len(data) > limit:
        raise error(f"{what} {path} is larger than {limit} bytes; it cannot be one")
    return data


def _same(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return final_path(a) == final_path(b)


def check_outputs(
    outputs: Mapping[str, str | Path | None],
    inputs: Iterable[str | Path | None] = (),
    *,
    force: bool = False,
    force_flag: str = "--force",
    parts: Iterable[str] = (),
) -> None:
    """Refuse, before any work, outputs that would destroy something or cannot be written.

    ``outputs`` maps an option name (``--out``) to its path (None: not asked for);
    ``inputs`` are the files read. ``parts``: the options whose output is a recording,
    written via ``<path>.part``; an existing ``.part`` (a recording that was stopped) is
    kept unless ``force``."""
    given = [(opt, Path(p)) for opt, p in outputs.items() if p is not None and str(p) != ""]
    ins = [Path(p) for p in inputs if p is not None and str(p) != ""]
    parts = set(parts)
    for i, (opt, out) in enumerate(given):
        for src in ins:
            if src.exists() and _same(out, src):
                raise RecordingError(
                    f"{opt} {out} is the input {src} (the same file); write to another path"
                )
        for opt2, out2 in given[:i]:
            if _same(out, out2):
                raise RecordingError(f"{opt} {out} is also {opt2}; give each output its own path")
        _check_one(opt, out, force, force_flag)
        if opt in parts and part_path(out).exists() and not force:
            raise RecordingError(
                f"{part_path(out)} exists: a recording that was stopped before it finished "
                f"(check it with `crn-hil info {part_path(out)}`); move it away or pass "
                f"{force_flag} to overwrite it"
            )


def _check_one(opt: str, out: Path, force: bool, force_flag: str) -> None:
    parent = out.parent if str(out.parent) else Path(".")
    if out.is_dir():
        raise RecordingError(f"{opt} {out} is a directory; give a file name")
    if out.exists() or out.is_symlink():
        if not out.exists() or not stat.S_ISREG(out.stat().st_mode):
            raise RecordingError(f"{opt} {out} exists and is not a regular file; choose a file")
        if not force:
            raise RecordingError(
                f"{out} already exists; pass {force_flag} to overwrite it or choose another path"
            )
    if not parent.is_dir():
        raise RecordingError(f"{opt} {out}: directory {parent} does not exist; create it first")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise RecordingError(f"{opt} {out}: directory {parent} is not writable")


@contextlib.contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block ends
    normally, remove it if it raises (whatever ``path`` held before is left as it was)."""
    import tempfile  # here: the tape reader process imports this module and needs no more

    dst = final_path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{dst.name}.", suffix=".tmp", dir=dst.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o666 & ~_umask())
        os.replace(tmp_path, dst)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        raise


def write_atomic(path: str | Path, data: bytes | str) -> Path:
    """Write ``data`` (str as UTF-8) to ``path`` through ``atomic_output``."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    with atomic_output(path) as tmp:
        tmp.write_bytes(raw)
    return Path(path)


def publish(part: str | Path, path: str | Path) -> None:
    """Rename a finished ``.part`` file onto its final name."""
    os.replace(part, final_path(path))


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
