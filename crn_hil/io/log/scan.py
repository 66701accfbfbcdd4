"""A lean, streaming MCAP reader for one topic, and a pump that runs it in its own process.

``topic_payloads(path, topic)`` yields (schema name, payload) of every message on one topic
in file order: it decompresses each chunk once (checking its CRC) and parses only record
headers, so a replay reads a recording's tape without decoding anything else.

``python -m crn_hil.io.log.scan PATH TOPIC`` writes the same stream to stdout as frames
(kind byte, two lengths, schema, payload), and ``PumpReader`` starts that process and reads
the frames back, so a replay can read and decompress the ~175 MB file on the other core: a
reader thread in the replaying process competes with the emulator and nodes for the GIL
(measured: the replay's main thread ran ~1.5x slower). Deliberately imports nothing heavy
(start-up ~40 ms). ``crn_hil.io.log.reader.RunLog.payloads`` opens either.
"""

from __future__ import annotations

import fcntl
import os
import struct
import subprocess
import sys
import weakref
import zlib
from collections.abc import Iterator
from contextlib import suppress
from pathlib import Path
from typing import Protocol

import zstandard

from crn_hil.errors import RecordingError
from crn_hil.files import open_regular

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: a chunk is never decompressed to more than this (crn-hil writes chunks of at most
#: 64 MiB plus one message, and a message is bounded by the scenario limits)
MAX_CHUNK_BYTES = 256 << 20
#: nor to more than this many times its compressed size plus the slack (recorded IQ is
#: noise-like: crn-hil's chunks compress 1.1-1.4x; a decompression bomb claims thousands)
MAX_RATIO, RATIO_SLACK = 64, 64 << 10
_LAST_OPCODE = 0x0F  # DataEnd; anything above (or 0) is not an MCAP record
# MCAP opcodes (https://mcap.dev/spec)
_OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_RECORD = struct.Struct("<BQ")
_CHUNK_HEAD = struct.Struct("<QQQI")  # start time, end time, uncompressed size, crc

# pump frames: kind, schema length, payload length, then the two byte strings
PUMP_HEAD = struct.Struct("<BII")
PUMP_MESSAGE, PUMP_ERROR, PUMP_END = 0, 1, 2


class Bad(ValueError):
    """A record that is not what its bytes claim (the reason is the message)."""


def _string(buf, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise Bad("a string runs past the end of its record")
    return bytes(buf[pos : pos + n]).decode(), pos + n


def decompress(compression: str, data, size: int, dctx=None) -> bytes:
    """A chunk's records: at most ``size`` bytes, which must be plausible for the data.
    ``dctx``: a zstd decompression context to reuse (one per reader, not per chunk)."""
    if size > MAX_CHUNK_BYTES or size > MAX_RATIO * len(data) + RATIO_SLACK:
        raise Bad(
            f"a chunk claims {size} uncompressed bytes from {len(data)} compressed ones; "
            f"refused (at most {MAX_CHUNK_BYTES}, and {MAX_RATIO}x its compressed size)"
        )
    try:
        if compression == "zstd":
            declared = zstandard.frame_content_size(bytes(data[:18]))
            if declared not in (-1, size):
                raise Bad(f"a chunk's zstd frame declares {declared} bytes, its record {size}")
            dctx = dctx or zstandard.ZstdDecompressor()
            raw = dctx.decompress(data, max_output_size=size)
        elif compression == "lz4":
            import lz4.frame

            raw = lz4.frame.LZ4FrameDecompressor().decompress(bytes(data), max_length=size + 1)
        elif compression == "":
            raw = bytes(data)
        else:
            raise Bad(f"a chunk has the unknown compression {compression!r}")
    except Bad:
        raise
    except (zstandard.ZstdError, RuntimeError, OSError, ValueError) as exc:
        raise Bad(f"a chunk does not decompress ({type(exc).__name__}: {exc})") from None
    if len(raw) != size:
        raise Bad(f"a chunk decompresses to {len(raw)} bytes, its record says {size}")
    return raw


def topic_payloads(path: str | Path, topic: str) -> Iterator[tuple[str, bytes]]:
    """(schema name, payload) of every message on ``topic``, in file order, streamed.

    A lean MCAP reader for replay: it decompresses each chunk once (checking its CRC) and
    parses only the record headers, copying out just the wanted messages; everything else
    (message indexes, other topics) is skipped. On a truncated file it stops after the last
    complete chunk, like ``RunLog.messages``. A damaged chunk (CRC, decompression, a
    record that does not fit) raises RecordingError; a chunk is never decompressed beyond
    the size it records (``decompress``); an unknown opcode ends the scan."""
    schemas: dict[int, str] = {}
    channels: dict[int, str] = {}  # id -> schema name, wanted topic only
    dctx = zstandard.ZstdDecompressor()
    with open_regular(path, "recording") as f:
        size = os.fstat(f.fileno()).st_size
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise RecordingError(f"{path} is not an MCAP file (bad magic bytes)")

        def records(buf) -> Iterator[tuple[str, bytes]]:
            pos, end = 0, len(buf)
            while pos + 9 <= end:
                op, length = _RECORD.unpack_from(buf, pos)
                pos += 9
                body, pos = pos, pos + length
                if pos > end:
                    raise Bad("a record runs past the end of its chunk")
                if op == _OP_MESSAGE:
                    (cid,) = _U16.unpack_from(buf, body)
                    schema = channels.get(cid)
                    if schema is not None:
                        yield schema, bytes(buf[body + 22 : pos])
                elif op == _OP_CHANNEL:
                    (cid,) = _U16.unpack_from(buf, body)
                    (sid,) = _U16.unpack_from(buf, body + 2)
                    name, _ = _string(buf, body + 4)
                    if name == topic:
                        channels[cid] = schemas.get(sid, "")
                elif op == _OP_SCHEMA:
                    (sid,) = _U16.unpack_from(buf, body)
                    schemas[sid] = _string(buf, body + 2)[0]

        at = len(MCAP_MAGIC)
        while True:
            head = f.read(9)
            if len(head) < 9:
                return
            op, length = _RECORD.unpack(head)
            if op == _OP_FOOTER or not 0 < op <= _LAST_OPCODE or length > size - at - 9:
                return  # the end, or not a record (zeros, a cut record): the readable part ends
            at += 9 + length
            if op not in (_OP_CHUNK, _OP_SCHEMA, _OP_CHANNEL):
                f.seek(length, 1)
                continue
            body = f.read(length)
            if len(body) < length:
                return  # cut inside this record: what came before is all there is
            try:
                if op != _OP_CHUNK:
                    yield from records(head + body)
                    continue
                yield from records(memoryview(_chunk_data(body, dctx)))
            except (Bad, struct.error, UnicodeDecodeError) as exc:
                raise RecordingError(
                    f"{path}: the record at offset {at - 9 - length} is damaged ({exc}); "
                    f"`crn-hil info {path}` checks the whole file"
                ) from None


def _chunk_data(body: bytes, dctx) -> bytes:
    """The decompressed, CRC-checked records of a chunk record's ``body``."""
    if len(body) < _CHUNK_HEAD.size + 4:
        raise Bad("a chunk record is too short")
    _, _, size, crc = _CHUNK_HEAD.unpack_from(body, 0)
    compression, pos = _string(body, _CHUNK_HEAD.size)
    (n,) = _U64.unpack_from(body, pos)
    if pos + 8 + n != len(body):
        raise Bad("a chunk's data length does not match its record length")
    raw = decompress(compression, memoryview(body)[pos + 8 :], size, dctx)
    if crc and zlib.crc32(raw) != crc:
        raise Bad("a chunk fails its CRC (its bytes changed after it was written)")
    return raw


def pump(path: str, topic: str, out) -> None:
    """Write ``topic_payloads(path, topic)`` to the binary stream ``out`` as pump frames,
    then an end frame; an error becomes an error frame (its message as the payload)."""
    try:
        for schema, payload in topic_payloads(path, topic):
            name = schema.encode()
            out.write(PUMP_HEAD.pack(PUMP_MESSAGE, len(name), len(payload)))
            out.write(name)
            out.write(payload)
    except (RecordingError, OSError) as exc:
        text = str(exc).encode()
        out.write(PUMP_HEAD.pack(PUMP_ERROR, 0, len(text)) + text)
    out.write(PUMP_HEAD.pack(PUMP_END, 0, 0))
    out.flush()


class PayloadStream(Protocol):
    """(schema name, payload) pairs in file order; ``close()`` stops the reading."""

    def __iter__(self) -> Iterator[tuple[str, bytes]]: ...

    def __next__(self) -> tuple[str, bytes]: ...

    def close(self) -> None: ...


_PIPE_BYTES = 1 << 20  # the pump runs up to ~7 tape frames ahead (Linux caps pipes at 1 MiB)


class PumpReader:
    """``topic_payloads(path, topic)`` read from a ``python -m crn_hil.io.log.scan`` child
    process: the file's reading, CRC checks and decompression run there, outside this
    process's GIL. The order of messages is the file's, so results do not depend on
    timing. An error in the child is raised here as RecordingError. ``close()`` stops it."""

    def __init__(self, path: str | Path, topic: str):
        self.path = Path(path)
        self.topic = topic
        # the child imports this very copy of crn_hil, installed or not
        root = str(Path(__file__).resolve().parents[3])
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [root, env.get("PYTHONPATH")]))
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "crn_hil.io.log.scan", str(self.path), topic],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=env,
        )
        self._out = self._proc.stdout
        with suppress(OSError, AttributeError):  # a larger pipe where the OS allows it
            fcntl.fcntl(self._out.fileno(), fcntl.F_SETPIPE_SZ, _PIPE_BYTES)
        self._finalizer = weakref.finalize(self, _stop, self._proc)
        self._done = False

    def _read(self, n: int) -> bytes:
        data = self._out.read(n)
        if len(data) < n:
            err = self._proc.stderr.read().decode(errors="replace").strip()
            self.close()
            raise RecordingError(
                f"{self.path}: the {self.topic} reader process stopped unexpectedly"
                + (f": {err.splitlines()[-1]}" if err else "")
            )
        return data

    def __iter__(self) -> PumpReader:
        return self

    def __next__(self) -> tuple[str, bytes]:
        if self._done:
            raise StopIteration
        kind, n_schema, n_payload = PUMP_HEAD.unpack(self._read(PUMP_HEAD.size))
        schema = self._read(n_schema).decode() if n_schema else ""
        payload = self._read(n_payload) if n_payload else b""
        if kind == PUMP_END:
            self._done = True
            raise StopIteration
        if kind == PUMP_ERROR:
            self._done = True
            raise RecordingError(payload.decode(errors="replace"))
        return schema, payload

    def close(self) -> None:
        self._done = True
        self._finalizer()


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait()
    for stream in (proc.stdout, proc.stderr):
        if stream is not None:
            stream.close()


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: python -m crn_hil.io.log.scan PATH TOPIC", file=sys.stderr)
        return 2
    try:
        pump(argv[0], argv[1], sys.stdout.buffer)
    except BrokenPipeError:  # the reader stopped early (a replay of a prefix): not an error
        pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
