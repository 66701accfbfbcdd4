"""The time base of a run: frame k's time on the Unix epoch, from the scenario's start time.

``[run] start_time`` is the UTC time at which frame 0 starts, kept as one canonical text
(``YYYY-MM-DDTHH:MM:SS[.ffffff]Z``) so that the same scenario always gives the same bytes.
Frame k is logged at its middle: ``start_ns + round((k + 0.5) * frame_s * 1e9)`` ns since
1970-01-01T00:00:00Z. It is a fixed input, never the wall clock.
"""

from __future__ import annotations

import functools
from datetime import UTC, datetime
from typing import Any

from crn_hil.errors import ScenarioError

DEFAULT_START_TIME = "2024-01-01T00:00:00Z"
#: start times every reader holds (Foxglove's time has unsigned 32-bit seconds)
START_TIME_RANGE = ("1970-01-01T00:00:00Z", "2100-01-01T00:00:00Z")
_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


def utc_text(value: Any, where: str = "start time") -> str:
    """An ISO 8601 time with its zone (a string, or a TOML offset date-time) as the
    canonical UTC text; ScenarioError says what is wrong with anything else."""
    shown = repr(value)[:40]
    try:
        t = value if isinstance(value, datetime) else datetime.fromisoformat(value)
    except (TypeError, ValueError):
        raise ScenarioError(
            f'{where} = {shown}: expected an ISO 8601 UTC time, e.g. "{DEFAULT_START_TIME}"'
        ) from None
    if t.utcoffset() is None:
        raise ScenarioError(f"{where} = {shown} has no time zone: add Z for UTC")
    t = t.astimezone(UTC)
    text = t.strftime("%Y-%m-%dT%H:%M:%S") + (f".{t.microsecond:06d}Z" if t.microsecond else "Z")
    lo, hi = START_TIME_RANGE
    if not lo <= text < hi or len(text) not in (20, 27):  # %Y leaves years < 1000 unpadded
        raise ScenarioError(f"{where} = {shown} is out of range: allowed {lo} to {hi}")
    return text


@functools.cache  # a run asks for its one start time with every message it logs
def unix_ns(start_time: str) -> int:
    """Integer ns since the Unix epoch of a canonical UTC text (``utc_text``)."""
    d = datetime.fromisoformat(start_time) - _EPOCH
    return (d.days * 86_400 + d.seconds) * 1_000_000_000 + d.microseconds * 1_000


def utc_of_ns(t_ns: int) -> str:
    """The UTC text of a Unix-epoch ns time, to the ns (``2024-01-01T00:00:00.026214400Z``)."""
    s, ns = divmod(t_ns, 1_000_000_000)
    return datetime.fromtimestamp(s, UTC).strftime("%Y-%m-%dT%H:%M:%S") + f".{ns:09d}Z"


def frame_offset_ns(frame_s: float, frame: int) -> int:
    """Time of the middle of frame ``frame`` after the start of frame 0, in ns."""
    return round((frame + 0.5) * frame_s * 1e9)
