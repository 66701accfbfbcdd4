"""Recovery of a truncated or damaged recording into a valid, indexed file.

Every intact record is copied: a chunk that fails its CRC (or does not decompress) is
skipped and the chunks after it are kept; a cut tail ends the copy. Channel and schema
definitions lost with a damaged chunk are taken from the summary section when the file
has one. Metadata records are copied byte for byte, digest included, so a damaged record
stays visibly damaged. The output is written under a temporary name and renamed when
complete. ``Recovery.missing_frames`` names the frames of which a per-frame topic lost
its message.
"""

from __future__ import annotations

import functools
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from crn_hil.errors import CrnHilError
from crn_hil.files import atomic_output, check_outputs
from crn_hil.io.log import topics
from crn_hil.io.log.parse import Skipped
from crn_hil.io.log.reader import Integrity, RunLog, open_run_log
from crn_hil.io.log.writer import LIBRARY

_ONE_PER_FRAME = ("frame", "node")  # catalog ``per``: one message per frame on the topic


@dataclass
class Recovery:
    """What ``recover`` kept and what it left out."""

    integrity: Integrity  # of the source
    messages: int = 0  # written
    skipped: list[Skipped] = field(default_factory=list)
    dropped: int = 0  # messages on a channel whose definition was lost
    missing_frames: list[int] = field(default_factory=list)

    def lines(self) -> list[str]:
        """What ``crn-hil info --recover`` prints about what was left out."""
        out = [f"skipped     {s.length} bytes at offset {s.offset}: {s.reason}" for s in
               self.skipped]  # fmt: skip
        if self.dropped:
            out.append(f"dropped     {self.dropped} messages on channels declared in lost data")
        if self.missing_frames:
            out.append(f"missing     frames {frame_ranges(self.missing_frames)} (incomplete)")
        return out


def frame_ranges(frames: list[int]) -> str:
    """``[3, 4, 5, 9]`` -> ``"3..5, 9"``."""
    parts, start = [], None
    for i, k in enumerate(frames):
        if start is None:
            start = k
        if i + 1 == len(frames) or frames[i + 1] != k + 1:
            parts.append(str(k) if k == start else f"{start}..{k}")
            start = None
    return ", ".join(parts)


def recover(src: str | Path, dst: str | Path, *, force: bool = False) -> Recovery:
    """Write every intact record of ``src`` (truncated or damaged) into a valid, indexed
    MCAP ``dst``. ``dst`` may not be ``src`` (hard links included) and is not overwritten
    unless ``force``."""
    log = open_run_log(Path(src), check_metadata=False)
    check_outputs({"--recover": dst}, [src], force=force)
    with atomic_output(dst) as tmp, open(tmp, "wb") as fp:
        done = _copy(log, fp)
    done.integrity = log.scan()
    return done


def _copy(log: RunLog, fp) -> Recovery:
    w = Writer(fp, chunk_size=1 << 20, compression=CompressionType.ZSTD, enable_data_crcs=True)
    summary = log.summary
    known_schemas = dict(summary.schemas) if summary else {}
    known_channels = dict(summary.channels) if summary else {}
    smap: dict[int, int] = {0: 0}
    cmap: dict[int, int | None] = {}
    done = Recovery(Integrity(False, 0, 0, 0, 0))
    per_frame: dict[str, Counter] = {}
    frame_of = _frame_clock(log)
    started = False

    def channel_id(cid: int) -> int | None:
        if cid not in cmap:
            ch = known_channels.get(cid)
            sid = None if ch is None else schema_id(ch.schema_id)
            cmap[cid] = None if sid is None else w.register_channel(
                ch.topic, ch.message_encoding, sid, dict(ch.metadata)
            )  # fmt: skip
        return cmap[cid]

    def schema_id(sid: int) -> int | None:
        if sid not in smap and sid in known_schemas:
            s = known_schemas[sid]
            smap[sid] = w.register_schema(s.name, s.encoding, s.data)
        return smap.get(sid)

    records = log.records(salvage=True)
    for rec, _ in records:
        if isinstance(rec, Header) and not started:
            w.start(profile=rec.profile, library=rec.library)
            started = True
        elif isinstance(rec, Schema):
            known_schemas.setdefault(rec.id, rec)
        elif isinstance(rec, Channel):
            known_channels.setdefault(rec.id, rec)
        elif isinstance(rec, Message):
            cid = channel_id(rec.channel_id)
            if cid is None:
                done.dropped += 1
                continue
            w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
            done.messages += 1
            if frame_of is not None:
                topic = known_channels[rec.channel_id].topic
                per_frame.setdefault(topic, Counter())[frame_of(rec.log_time)] += 1
        elif isinstance(rec, Metadata):
            if not started:
                w.start(profile="", library=LIBRARY)
                started = True
            w.add_metadata(rec.name, dict(rec.metadata))
    if not started:
        w.start(profile="", library=LIBRARY)
    w.finish()
    done.skipped = list(log._skipped)
    done.missing_frames = _missing(per_frame)
    return done


def _frame_clock(log: RunLog) -> Callable[[int], int] | None:
    """Log time ns -> frame, on the recording's own time base."""
    try:
        scenario = log.scenario
    except CrnHilError:
        return None  # a damaged run record: frames cannot be told apart
    return functools.partial(topics.frame_of_log_time, scenario)


def _missing(per_frame: dict[str, Counter]) -> list[int]:
    """Frames up to the last one read in which a one-per-frame topic has no message."""
    fixed = {}
    for topic, counts in per_frame.items():
        try:
            per = topics.spec_of(topic).per
        except CrnHilError:
            continue
        if per in _ONE_PER_FRAME:
            fixed[topic] = counts
    if not fixed:
        return []
    last = max(max(c) for c in fixed.values())
    return [k for k in range(last + 1) if any(c.get(k, 0) == 0 for c in fixed.values())]
