"""Reading a recording: ``open_run_log(path)`` is the one way in.

``RunLog`` streams records in file order (which is log-time order) with the bounded parser
of ``parse.py``, so it works on truncated files, keeps memory flat and reports integrity
(CRCs, metadata digests, damaged chunks); where a complete file's summary answers a
question (message counts, a metadata record) it seeks instead of scanning;
``payloads(topic)`` is the lean one-topic scan of ``scan.py``, in this thread or in a
child process. Only regular files are opened. Reading parses bytes only; nothing is
unpickled or evaluated.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Iterator
from contextlib import closing
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

from mcap.records import Channel, Footer, Header, Message, Metadata, Schema, Statistics
from mcap.summary import Summary

from crn_hil.errors import RecordingError
from crn_hil.files import open_regular
from crn_hil.io.log import codec, topics
from crn_hil.io.log.parse import RecordScanner, Skipped, read_metadata_at, read_summary
from crn_hil.io.log.run_info import (
    BUS_METADATA_NAME,
    DROP_REASONS,
    RUN_METADATA_NAME,
    RunInfo,
    metadata_damage,
    run_info_from_metadata,
)
from crn_hil.io.log.scan import MCAP_MAGIC, PayloadStream, PumpReader, topic_payloads
from crn_hil.run.metrics import TrialResult
from crn_hil.scenario import Scenario, scenario_from_dict


@dataclass(frozen=True)
class LogMessage:
    topic: str
    schema: str
    log_time: int
    data: bytes

    def decode(self) -> Any:
        """The crn_hil message; foxglove.* views are returned as their raw bytes."""
        if self.schema.startswith("foxglove."):
            return self.data
        return codec.decode(self.schema, self.data)


@dataclass
class TopicStats:
    messages: int = 0
    bytes: int = 0
    first_ns: int | None = None
    last_ns: int | None = None


@dataclass
class Integrity:
    """What a full scan found. ``complete``: footer reached, every CRC and metadata digest
    matches, the summary statistics agree. ``skipped``: damaged regions read past."""

    complete: bool
    file_bytes: int
    valid_bytes: int  # bytes up to the end of the last complete record
    messages: int  # messages readable (all of them if complete)
    chunks: int  # complete chunks read
    error: str | None = None
    summary_messages: int | None = None  # from the Statistics record, if present
    skipped: list[Skipped] = field(default_factory=list)
    damaged_metadata: dict[str, str] = field(default_factory=dict)  # name -> why
    problems: list[str] = field(default_factory=list)  # other damage found (unread messages)

    @property
    def damaged(self) -> bool:
        return bool(self.skipped or self.damaged_metadata or self.problems)

    def describe(self) -> str:
        if self.complete:
            return f"complete ({self.messages} messages in {self.chunks} chunks, indexed)"
        fix = "run `crn-hil info FILE --recover OUT.mcap`"
        if self.damaged:
            what = [f"metadata record {n}: {why}" for n, why in self.damaged_metadata.items()]
            what += [f"{s.length} bytes at offset {s.offset}: {s.reason}" for s in self.skipped]
            what += self.problems
            return (
                f"DAMAGED: {'; '.join(what)}; {self.messages} messages in {self.chunks} intact "
                f"chunks are readable; {fix}"
            )
        lost = self.file_bytes - self.valid_bytes
        if lost:
            tail = f"the last {lost} bytes are an incomplete record ({self.error})"
        elif self.error is None or self.error.startswith("no footer"):
            tail = (
                "the file ends after a complete record but has no footer: the writer was "
                "stopped before it finished"
            )
        else:
            tail = self.error
        return (
            f"TRUNCATED: {self.messages} messages in {self.chunks} complete chunks are "
            f"recoverable ({self.valid_bytes} of {self.file_bytes} bytes; {tail}); {fix}"
        )


def _check_magic(path: Path) -> None:
    with open_regular(path, "recording") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        what = "empty" if not head else "not an MCAP file (bad magic bytes)"
        raise RecordingError(f"{path} is {what}; expected a recording written by crn-hil record")


class RunLog:
    """A recording opened for reading (``open_run_log``).

    ``check_metadata``: refuse a recording whose ``crn-hil.run`` record is damaged (its
    digest does not match); ``info`` opens with it off to show what the record says."""

    def __init__(self, path: Path, *, check_metadata: bool = True):
        self.path = path
        _check_magic(path)
        self.metadata: dict[str, dict[str, str]] = {}
        self.damaged_metadata: dict[str, str] = {}
        self.header: Header | None = None
        self._integrity: Integrity | None = None
        self.topic_stats: dict[str, TopicStats] = {}
        # the run metadata is written right after the header: read just the start
        with closing(self.records()) as records:
            for rec, _ in records:
                if isinstance(rec, Metadata | Message | Channel | Schema):
                    break
        damage = self.damaged_metadata.get(RUN_METADATA_NAME)
        if damage and check_metadata:
            raise RecordingError(
                f"{path}: the {RUN_METADATA_NAME} metadata record is damaged ({damage}); its "
                "scenario, seed and policy cannot be trusted (`crn-hil info` shows it)"
            )
        self.info_error: str | None = None  # why ``info`` is None (check_metadata off)
        try:
            self.info: RunInfo = self._run_info()
        except RecordingError as exc:
            if check_metadata:
                raise
            self.info, self.info_error = None, str(exc)  # type: ignore[assignment]

    def _run_info(self) -> RunInfo:
        if RUN_METADATA_NAME not in self.metadata:
            raise RecordingError(
                f"{self.path} has no {RUN_METADATA_NAME} metadata record; it was not "
                "written by crn-hil record (or is cut or damaged before its first record)"
            )
        return run_info_from_metadata(self.metadata[RUN_METADATA_NAME])

    @property
    def scenario(self) -> Scenario:
        if self.info is None:
            raise RecordingError(self.info_error or f"{self.path} has no usable run metadata")
        return scenario_from_dict(self.info.scenario)

    def records(self, *, salvage: bool = False) -> Iterator[tuple[Any, int]]:
        """(record, file offset after it) in file order. On a cut or damaged file it stops
        at the last good record and leaves the reason in ``self._stop``; with ``salvage``
        it skips damaged chunks instead (listed in ``self._skipped``)."""
        with open_regular(self.path, "recording") as f:
            size = os_size(f)
            scanner = RecordScanner(f, size, salvage=salvage)
            self._stop: tuple[str | None, int] = (None, size)
            self._skipped = scanner.skipped
            for rec, pos in scanner:
                if isinstance(rec, Header):
                    self.header = rec
                elif isinstance(rec, Metadata):
                    self.metadata[rec.name] = dict(rec.metadata)
                    damage = metadata_damage(rec.name, rec.metadata)
                    if damage:
                        self.damaged_metadata[rec.name] = damage
                yield rec, pos
            self._stop = scanner.stop

    def messages(self, topics_wanted: Iterable[str] | None = None) -> Iterator[LogMessage]:
        """Messages (optionally of some topics) in file order = log-time order, streamed.

        On a truncated file yields every message of the complete chunks, then stops; see
        ``integrity`` for whether anything was cut."""
        wanted = set(topics_wanted) if topics_wanted is not None else None
        with closing(self._message_records()) as records:
            for topic, schema, rec, _ in records:
                if wanted is None or topic in wanted:
                    yield LogMessage(topic, schema, rec.log_time, rec.data)

    def _message_records(self, salvage: bool = False) -> Iterator[tuple[str, str, Message, int]]:
        schemas: dict[int, str] = {}
        channels: dict[int, Channel] = {}
        if salvage and self.summary is not None:  # definitions lost in a damaged chunk
            schemas = {k: v.name for k, v in self.summary.schemas.items()}
            channels = dict(self.summary.channels)
        with closing(self.records(salvage=salvage)) as records:
            yield from self._pair(records, schemas, channels, salvage)

    def _pair(self, records, schemas, channels, salvage) -> Iterator[tuple[str, str, Message, int]]:
        self.undeclared = 0  # salvage: messages whose channel was declared in a lost chunk
        for rec, pos in records:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec.name
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None or (ch.schema_id and ch.schema_id not in schemas):
                    if salvage:
                        self.undeclared += 1
                        continue
                    what = (
                        f"undeclared channel {rec.channel_id}"
                        if ch is None
                        else f"channel {ch.topic!r}, whose schema id {ch.schema_id} is undefined"
                    )
                    raise RecordingError(f"{self.path}: a message on {what}")
                yield ch.topic, schemas.get(ch.schema_id, ""), rec, pos
            elif isinstance(rec, Statistics):
                self._statistics = rec
            elif isinstance(rec, Footer):
                self._footer = True

    def decoded(self, topics_wanted: Iterable[str] | None = None) -> Iterator[tuple[str, int, Any]]:
        """(topic, log time ns, decoded message), streamed."""
        with closing(self.messages(topics_wanted)) as msgs:
            for m in msgs:
                yield m.topic, m.log_time, m.decode()

    def scan(self) -> Integrity:
        """Read the whole file once: per-topic statistics and integrity."""
        if self._integrity is not None:
            return self._integrity
        stats: dict[str, TopicStats] = {}
        self._statistics: Statistics | None = None
        self._footer = False
        n = 0
        chunk_ends: set[int] = set()
        for topic, _, rec, pos in self._message_records(salvage=True):
            s = stats.setdefault(topic, TopicStats())
            s.messages += 1
            s.bytes += len(rec.data)
            if s.first_ns is None:
                s.first_ns = rec.log_time
            s.last_ns = rec.log_time
            n += 1
            chunk_ends.add(pos)  # messages of one chunk all come after the whole chunk
        error, valid = self._stop
        size = self.path.stat().st_size
        summary_n = self._statistics.message_count if self._statistics is not None else None
        skipped = list(self._skipped)
        problems = []
        if self.undeclared:
            problems.append(
                f"{self.undeclared} messages are on channels without a definition (lost in a "
                "damaged chunk, or naming an undefined schema)"
            )
        complete = (
            self._footer and error is None and not skipped and not problems
            and not self.damaged_metadata
        )  # fmt: skip
        if complete and summary_n is not None and summary_n != n:
            complete, error = False, f"statistics say {summary_n} messages, {n} were read"
        if not complete and error is None and not self._footer:
            error = "no footer (the writer did not finish)"
        self.topic_stats = stats
        self._integrity = Integrity(
            complete, size, size if complete else valid, n, len(chunk_ends), error, summary_n,
            skipped, dict(self.damaged_metadata), problems,
        )  # fmt: skip
        return self._integrity

    @property
    def integrity(self) -> Integrity:
        return self.scan()

    # -- what a complete file's summary answers without a scan ------------------------------
    @cached_property
    def summary(self) -> Summary | None:
        """The summary section (seeking reader) of a complete file; None if it has none."""
        with open_regular(self.path, "recording") as f:
            return read_summary(f, os_size(f))

    def message_count(self, topic: str) -> int:
        """Messages on ``topic``: from the summary statistics, else by a streaming scan."""
        summary = self.summary
        if summary is not None and summary.statistics is not None:
            counts = summary.statistics.channel_message_counts
            return sum(
                counts.get(cid, 0) for cid, ch in summary.channels.items() if ch.topic == topic
            )
        self.scan()
        stats = self.topic_stats.get(topic)
        return stats.messages if stats is not None else 0

    def metadata_record(self, name: str) -> dict[str, str] | None:
        """The metadata record ``name`` (the last one of that name): through the summary's
        metadata index, else by a streaming scan; None if the file has none."""
        found: dict[str, str] | None = None
        indexes = [i for i in (self.summary.metadata_indexes if self.summary else []) if
                   i.name == name]  # fmt: skip
        if indexes:
            with open_regular(self.path, "recording") as f:
                rec = read_metadata_at(f, os_size(f), indexes[-1])
            found = None if rec is None or rec.name != name else dict(rec.metadata)
        if found is None:
            self.scan()
            found = self.metadata.get(name)
        damage = None if found is None else metadata_damage(name, found)
        if damage:
            raise RecordingError(
                f"{self.path}: the {name} metadata record is damaged ({damage}); it cannot be used"
            )
        return found

    def payloads(self, topic: str, *, child_process: bool = False) -> PayloadStream:
        """(schema name, payload) of every message on ``topic``, in file order, by the lean
        scan of ``scan.py``: in this thread, or read and decompressed by a child process
        (on the other core, outside this process's GIL). Call ``close()`` when done."""
        if child_process:
            return PumpReader(self.path, topic)
        return topic_payloads(self.path, topic)


def os_size(f) -> int:
    """The size of the open file ``f`` in bytes."""
    return os.fstat(f.fileno()).st_size


def open_run_log(path: str | Path, *, check_metadata: bool = True) -> RunLog:
    """Open a recording (complete or truncated); RecordingError if it is not one, or if
    its run metadata is damaged (unless ``check_metadata`` is off)."""
    return RunLog(Path(path), check_metadata=check_metadata)


def _number(v: Any) -> bool:
    return type(v) in (int, float) and math.isfinite(v) and v >= 0


def _frames(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(type(f) is int for f in v)


def _held(v: Any) -> bool:
    return (
        isinstance(v, dict)
        and set(v) == {"s", "node"}
        and _number(v["s"])
        and (v["node"] is None or type(v["node"]) is int)
    )


def _drop(v: Any) -> bool:
    return (
        isinstance(v, dict)
        and set(v) == {"frame", "reason"}
        and type(v["frame"]) is int
        and v["reason"] in DROP_REASONS
    )


def _names(v: Any) -> bool:
    return isinstance(v, list) and all(isinstance(x, str) for x in v)


#: the JSON fields of a ``crn-hil.bus`` record: what each maps its keys to (the keys are
#: node ids or frame indices, except the senders' topics); a field an older file lacks is {}
_BUS_JSON = {
    "missing": ("node ids to non-empty lists of frames", True, _frames),
    "deadline_misses_ms": ("frames to milliseconds", True, _number),
    "held_up": ("frames to {s, node}", True, _held),
    "dropped": ("node ids to {frame, reason}", True, _drop),
    "senders": ("topics to lists of names", False, _names),
}


def parse_bus_report(md: dict[str, str]) -> dict[str, Any]:
    """A ``crn-hil.bus`` record with its JSON fields parsed and checked (RecordingError if
    a field is not what the recorder writes)."""
    out: dict[str, Any] = dict(md)
    try:
        for name, (what, numbered, ok) in _BUS_JSON.items():
            d = json.loads(md.get(name, "{}"))
            if not isinstance(d, dict) or not all(
                (k.isdigit() or not numbered) and ok(v) for k, v in d.items()
            ):
                raise ValueError(f"{name} must map {what}")
            out[name] = d
    except (ValueError, RecursionError) as exc:
        raise RecordingError(f"the {BUS_METADATA_NAME} metadata record is invalid: {exc}") from None
    return out


def bus_report(path: str | Path) -> dict[str, object]:
    """The ``crn-hil.bus`` metadata of a distributed recording, JSON fields parsed ({} if
    none). Uses the summary's metadata index (a seek, not a scan) when the file is complete."""
    md = open_run_log(path).metadata_record(BUS_METADATA_NAME)
    return {} if md is None else parse_bus_report(md)


def trial_result_from_log(path: str | Path) -> TrialResult:
    """A ``TrialResult`` rebuilt from a recording's ``/truth/metrics`` (for the summary)."""
    log = open_run_log(path)
    info = log.info
    result = TrialResult(info.policy, info.trial, info.seed, dict(info.params))
    for _, _, msg in log.decoded([topics.METRICS]):
        result.append(msg.values)
    result.finish()
    return result
