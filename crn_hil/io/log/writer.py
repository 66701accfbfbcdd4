"""The MCAP writer of one run (``RunLogWriter``) and the metadata of its channels.

Chunked (zstd), written through an unbuffered file to ``<path>.part``, so a chunk is on
disk (in the OS) as soon as it is closed: a killed recording leaves ``<path>.part`` with
every closed chunk, which ``crn-hil info --recover`` turns into a valid file. When the
``with`` block ends without an exception (or is stopped by Ctrl-C / SIGTERM, a deliberate
stop) the finished file is renamed onto ``path``; on an error it is finished (valid,
indexed) but keeps the ``.part`` name, so whatever ``path`` held before stays. Chunk
CRCs and the data-section CRC are written, and every metadata record carries its SHA-256
(``crn:sha256``): a changed byte anywhere is found. The run metadata (``crn-hil.run``) is
written right after the header. Every payload is ``crn_hil.io.log.codec`` bytes (or a
Foxglove view); one time base: Unix-epoch ns from the scenario's start time, frame k at
mid-frame. Signals that
arrive while a record is being written are held until it is stored, so the footer never
counts a message the file lacks.
"""

from __future__ import annotations

import contextlib
import json
import signal
import threading
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from crn_hil import __version__
from crn_hil.errors import RecordingError
from crn_hil.files import final_path, part_path, publish
from crn_hil.io.log import DEFAULT_CHUNK_SIZE, codec, topics
from crn_hil.io.log.run_info import RUN_METADATA_NAME, RunInfo, run_metadata, seal_metadata
from crn_hil.scenario import Scenario, scenario_from_dict

LIBRARY = f"crn-hil/{__version__}"
MAX_CHUNK_SIZE = 64 << 20  # readers refuse chunks that claim much more (decompression bombs)
_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


_HELD = (signal.SIGTERM, signal.SIGINT)
_depth = 0  # nesting of signals_deferred blocks in the main thread


@contextlib.contextmanager
def signals_deferred():
    """Hold SIGTERM and SIGINT until the outermost such block is done, then deliver them.

    The hold is at the Python level: the kernel may hand a process-directed signal to any
    thread (numpy's BLAS threads included, so masking this thread is not enough), and
    Python runs the handler in the main thread at its next bytecode, wherever that is.
    Nested blocks cost only a counter (the frame writer holds a whole frame)."""
    global _depth
    if _depth or threading.current_thread() is not threading.main_thread():
        # nested (the outer block holds them), or not the main thread (handlers never run here)
        _depth += 1
        try:
            yield
        finally:
            _depth -= 1
        return
    pending: list[int] = []
    saved = {}
    for sig in _HELD:
        if signal.getsignal(sig) is not None:  # None: set outside Python; left alone
            saved[sig] = signal.signal(sig, lambda s, _frame: pending.append(s))
    _depth = 1
    try:
        yield
    finally:
        _depth = 0
        for sig, handler in saved.items():
            signal.signal(sig, handler)
        for sig in dict.fromkeys(pending):
            signal.raise_signal(sig)  # to the handler restored above (or the default action)


def channel_metadata(topic: str, scenario: Scenario | None) -> dict[str, str]:
    spec = topics.spec_of(topic)
    md = {"crn:kind": spec.kind, "crn:holds": spec.holds}
    if spec.kind == "truth":
        md["crn:truth"] = "true"  # not a measurement: never feed to a node or the CC
    if spec.kind == "metrics":
        md["crn:truth"] = "derived from truth"
    if spec.schema in ("crn_hil.IQBlock", "crn_hil.TapeFrame") and scenario is not None:
        freqs = [scenario.centre_hz(n) for n in range(scenario.channels.count)]
        md.update(
            {
                "core:datatype": "ci16_le",
                "core:sample_rate": repr(float(scenario.sample_rate_hz)),
                "core:frequency": "per message: crn:channel_frequencies_hz[channel]",
                "crn:channel_frequencies_hz": json.dumps(freqs),
                "crn:scale": "volts per count: cube_scale / listen_scale / scale[channel]",
                "crn:pri_s": repr(float(scenario.radar.pri_s)),
            }
        )
        if spec.schema == "crn_hil.IQBlock":
            md["crn:layout"] = (
                "cube (subarray, pulse, gate sample, I/Q) from fast-time sample gate_start; "
                "listen (channel, sample, I/Q)"
            )
        else:
            md["crn:layout"] = "iq (channel, subarray, pulse, gate sample, I/Q)"
    return md


class _DirectFile:
    """Write-through file: every write goes to the OS at once (no user-space buffer), so a
    chunk the MCAP writer has closed survives a kill -9. (A RawIOBase would be wrapped in a
    BufferedWriter by the mcap Writer, hence a plain object.)"""

    def __init__(self, raw):
        self._raw = raw
        self._pos = 0

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        done = 0
        while done < len(view):
            n = self._raw.write(view[done:])
            if not n:
                raise OSError("short write")
            done += n
        self._pos += done
        return done

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self._raw.close()


class RunLogWriter:
    """Context-managed MCAP writer for one run.

    >>> with RunLogWriter("run.mcap") as w:        # doctest: +SKIP
    ...     w.start(info)
    ...     w.write("/cc/state", t_ns, codec.encode(state))
    """

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "zstd",
        force: bool = False,
        keep_partial: bool = True,
    ):
        self.path = Path(path)
        if compression not in _COMPRESSION:
            raise RecordingError(f"compression {compression!r}: use one of {sorted(_COMPRESSION)}")
        if not 1024 <= chunk_size <= MAX_CHUNK_SIZE:
            raise RecordingError(
                f"chunk size {chunk_size}: use 1024 to {MAX_CHUNK_SIZE} bytes (the default is "
                f"{DEFAULT_CHUNK_SIZE})"
            )
        self.part = part_path(final_path(self.path))  # beside the file it becomes
        self.chunk_size = chunk_size
        self.compression = compression
        self.force = force
        # keep_partial: a run stopped by Ctrl-C/SIGTERM is renamed (it holds the frames so
        # far), one that failed stays <path>.part; off (replay): any exception deletes it
        self.keep_partial = keep_partial
        self._fp = None
        self._w: Writer | None = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._scenario: Scenario | None = None
        self.messages = 0
        self.payload_bytes = 0
        self.finished = False
        self.published = False  # renamed from <path>.part onto path

    # -- lifecycle --------------------------------------------------------------------------
    def start(self, info: RunInfo) -> None:
        if self._w is not None:
            raise RecordingError("RunLogWriter.start called twice")
        if self.path.exists() and not self.force:
            raise RecordingError(
                f"{self.path} already exists; pass --force to overwrite it or choose another path"
            )
        mode = "wb" if self.force else "xb"
        try:
            self._fp = _DirectFile(open(self.part, mode, buffering=0))  # noqa: SIM115
        except FileExistsError:
            raise RecordingError(
                f"{self.part} exists: a recording that was stopped before it finished (check "
                f"it with `crn-hil info {self.part}`); move it away or pass --force"
            ) from None
        except OSError as exc:
            raise RecordingError(
                f"cannot write {self.path}: {exc.strerror or exc}; check the directory exists "
                "and is writable"
            ) from None
        self._w = Writer(
            self._fp,
            chunk_size=self.chunk_size,
            compression=_COMPRESSION[self.compression],
            enable_data_crcs=True,
        )
        self._w.start(profile="", library=LIBRARY)
        self._scenario = scenario_from_dict(info.scenario)
        run_md = seal_metadata(RUN_METADATA_NAME, run_metadata(info))
        self._w.add_metadata(RUN_METADATA_NAME, run_md)

    def finish(self) -> None:
        """Write the footer and close the file (still ``<path>.part``: the ``with`` block
        renames it when it ends without an exception)."""
        if self._w is not None and not self.finished:
            with signals_deferred():  # a second SIGTERM/Ctrl-C must not cut the footer
                self._w.finish()
            self.finished = True
        if self._fp is not None:
            self._fp.close()
            self._fp = None

    def __enter__(self) -> RunLogWriter:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.finish()  # also on error: whatever was written becomes a valid, indexed file
        if self._w is None:
            return
        stopped = exc_type is not None and issubclass(exc_type, KeyboardInterrupt | SystemExit)
        if exc_type is None or (stopped and self.keep_partial):
            publish(self.part, self.path)  # complete, or stopped on purpose: it takes its name
            self.published = True
        elif not self.keep_partial:
            self.part.unlink(missing_ok=True)

    # -- writing ----------------------------------------------------------------------------
    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            assert self._w is not None
            sname = topics.schema_of(topic)
            sid = self._schemas.get(sname)
            sdef = codec.schema_def(sname)
            if sid is None:
                sid = self._w.register_schema(sdef.name, sdef.encoding, sdef.data)
                self._schemas[sname] = sid
            cid = self._w.register_channel(
                topic, sdef.message_encoding, sid, channel_metadata(topic, self._scenario)
            )
            self._channels[topic] = cid
        return cid

    def write(self, topic: str, log_time_ns: int, payload: bytes) -> None:
        """Write one pre-encoded payload (codec bytes, e.g. straight from the bus)."""
        if self._w is None or self.finished:
            raise RecordingError("RunLogWriter.write before start() or after finish()")
        cid = self._channel(topic)
        # A SIGTERM/Ctrl-C handler that raises must not land inside the writer: between
        # counting a message and storing it, or between closing a chunk and writing it, it
        # left footers whose statistics counted messages the file did not hold.
        with signals_deferred():
            self._w.add_message(cid, log_time=log_time_ns, data=payload, publish_time=log_time_ns)
        self.messages += 1
        self.payload_bytes += len(payload)

    def write_message(self, topic: str, log_time_ns: int, msg: Any) -> None:
        self.write(topic, log_time_ns, codec.encode(msg))

    def add_metadata(self, name: str, data: dict[str, str], *, sealed: bool = True) -> None:
        """An extra MCAP metadata record (e.g. the distributed run's bus report), with its
        digest; ``sealed`` False: exactly ``data``, as another tool reads it (the layout)."""
        if self._w is None or self.finished:
            raise RecordingError("RunLogWriter.add_metadata before start() or after finish()")
        with signals_deferred():
            self._w.add_metadata(name, seal_metadata(name, dict(data)) if sealed else dict(data))

    def flush(self) -> None:
        """Close the chunk in progress and hand it to the OS."""
        if self._w is not None and not self.finished:
            with signals_deferred():
                self._w.flush()

    @property
    def bytes_written(self) -> int:
        done = self.path if self.published else self.part
        return done.stat().st_size if done.exists() else 0
