"""Every MCAP topic of a run and its Zenoh key expression, in one place.

The topics are the patterns of ``crn_hil.io.log.catalog`` (in its order). A topic is
``/<path>`` (e.g. ``/node/3/iq``); on the bus the same message travels under
``crn/<run_id>/<path>`` (e.g. ``crn/r1/node/3/iq``) with the same bytes (``crn_hil.io.log.codec``).
``/viz/*`` topics are derived Foxglove views that the recorder computes; they never cross
the bus. Run metadata travels as ``crn/<run_id>/run/info`` and is written as the MCAP
metadata record ``crn-hil.run`` (no message topic).

Time base of every log: Unix-epoch integer ns from the scenario's ``[run] start_time``;
messages of frame k are logged at mid-frame, ``log_time_ns(scenario, k) = start_ns +
round((k + 0.5) * frame_s * 1e9)`` (``crn_hil.timebase``), one time base per file.
"""

from __future__ import annotations

import re

from crn_hil import timebase
from crn_hil.errors import RecordingError
from crn_hil.io.log import catalog, run_info
from crn_hil.io.log.catalog import Entry
from crn_hil.scenario import Scenario

KEY_PREFIX = "crn"
RUN_METADATA_NAME = run_info.RUN_METADATA_NAME
TopicSpec = Entry  # a catalog entry with a topic: pattern, schema, kind, rate, holds, on_bus
TOPICS: list[TopicSpec] = list(catalog.RECORDED)

_REGEX = [
    (re.compile("^" + re.escape(t.pattern).replace(r"\{m\}", r"(\d+)") + "$"), t) for t in TOPICS
]


iq = catalog.IQ.topic
estimate = catalog.ESTIMATE.topic
feedback = catalog.FEEDBACK.topic
range_doppler = catalog.RANGE_DOPPLER.topic
STATE = catalog.STATE.topic()
TAPE = catalog.TAPE.topic()
GEOMETRY = catalog.GEOMETRY.topic()
TRUTH = catalog.TRUTH.topic()
METRICS = catalog.METRICS.topic()
SCENE = catalog.SCENE.topic()
SCALARS = catalog.SCALARS.topic()
EVENTS = catalog.EVENTS.topic()
RUN_INFO_PATH = "/run/info"  # bus only: becomes the MCAP metadata record


_SPEC_OF: dict[str, TopicSpec] = {}  # concrete topic -> entry, filled as topics are seen


def spec_of(topic: str) -> TopicSpec:
    """The TopicSpec a concrete topic belongs to (RecordingError if none)."""
    spec = _SPEC_OF.get(topic)
    if spec is not None:
        return spec
    for rx, spec in _REGEX:
        if rx.match(topic):
            _SPEC_OF[topic] = spec
            return spec
    raise RecordingError(f"unknown topic {topic!r}")


def schema_of(topic: str) -> str:
    return spec_of(topic).schema


def _check_run_id(run_id: str) -> None:
    if not run_id or not re.fullmatch(r"[A-Za-z0-9_.-]+", run_id):
        raise RecordingError(
            f"run id {run_id!r} must be non-empty and use only letters, digits, '_', '.', '-'"
        )


def key_expr(run_id: str, topic: str) -> str:
    """Zenoh key expression of ``topic`` in run ``run_id``: ``crn/<run_id>/<path>``."""
    _check_run_id(run_id)
    if topic != RUN_INFO_PATH:
        spec = spec_of(topic)
        if not spec.on_bus:
            raise RecordingError(f"{topic} is a derived view; it is not sent over the bus")
    return f"{KEY_PREFIX}/{run_id}{topic}"


def run_key_prefix(run_id: str) -> str:
    """Key expression matching every message of a run: ``crn/<run_id>/**``."""
    _check_run_id(run_id)
    return f"{KEY_PREFIX}/{run_id}/**"


def topic_for_key(key: str) -> tuple[str, str | None, str]:
    """``crn/<run>/node/3/iq`` -> (run_id, "/node/3/iq", "crn_hil.IQBlock").

    Run info gives topic None (it is the metadata record) and schema crn_hil.RunInfo."""
    parts = key.split("/", 2)
    if len(parts) != 3 or parts[0] != KEY_PREFIX:
        raise RecordingError(f"key expression {key!r} is not of the form crn/<run>/<path>")
    run_id, topic = parts[1], "/" + parts[2]
    _check_run_id(run_id)
    if topic == RUN_INFO_PATH:
        return run_id, None, "crn_hil.RunInfo"
    spec = spec_of(topic)
    if not spec.on_bus:
        raise RecordingError(f"{topic} is a derived view; it is not sent over the bus")
    return run_id, topic, spec.schema


CONTROL_PATH = "ctl"  # bus-only lockstep/handshake keys: crn/<run>/ctl/<name>; never recorded


def control_key(run_id: str, name: str) -> str:
    """Key of a bus-only control message (readiness, release, select, drain, ack):
    ``crn/<run_id>/ctl/<name>``, e.g. ``ctl/release``, ``ctl/node/3/select``, ``ctl/alive/cc``."""
    _check_run_id(run_id)
    return f"{KEY_PREFIX}/{run_id}/{CONTROL_PATH}/{name}"


def is_control_key(key: str) -> bool:
    parts = key.split("/", 3)
    return len(parts) >= 3 and parts[0] == KEY_PREFIX and parts[2] == CONTROL_PATH


def start_ns(scenario: Scenario) -> int:
    """Unix-epoch ns of the start of frame 0 (``[run] start_time``)."""
    return timebase.unix_ns(scenario.run.start_time)


def log_time_ns(scenario: Scenario, frame: int) -> int:
    """Log time (Unix-epoch ns) of frame ``frame``: its middle."""
    return start_ns(scenario) + timebase.frame_offset_ns(scenario.frame_s, frame)


def frame_of_log_time(scenario: Scenario, t_ns: int) -> int:
    """The frame whose messages are logged at ``t_ns`` (the frame it falls in)."""
    return int((t_ns - start_ns(scenario)) // (scenario.frame_s * 1e9))


def topics_for(nodes: int) -> list[str]:
    """Every concrete topic of a run with ``nodes`` nodes, in table order."""
    out: list[str] = []
    for t in TOPICS:
        if "{m}" in t.pattern:
            out += [t.pattern.format(m=m) for m in range(nodes)]
        else:
            out.append(t.pattern)
    return out
