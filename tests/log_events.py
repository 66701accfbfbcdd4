"""The events of a recording, read back in Python: each ``/viz/events`` foxglove.Log decoded
with the schema stored in the file (the tests compare them with Foxglove's own reader)."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

from crn_hil.io.log import topics


class LoggedEvent(NamedTuple):
    log_time: int
    stamp_ns: int
    level: int
    name: str
    message: str


def recorded_events(path: Path) -> list[LoggedEvent]:
    out: list[LoggedEvent] = []
    cls = None
    with open(path, "rb") as f:
        for schema, _, msg in make_reader(f).iter_messages(topics=[topics.EVENTS]):
            if cls is None:
                pool = descriptor_pool.DescriptorPool()
                for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                    pool.Add(fd)
                cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            m = cls.FromString(msg.data)
            stamp = m.timestamp.seconds * 1_000_000_000 + m.timestamp.nanos
            out.append(LoggedEvent(msg.log_time, stamp, m.level, m.name, m.message))
    return out
