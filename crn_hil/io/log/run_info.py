"""Run metadata: the ``RunInfo`` of a run, and its MCAP metadata record ``crn-hil.run``.

On the bus the run info travels as compact JSON (``crn/<run_id>/run/info``); in a
recording it is the metadata record written right after the header (MCAP metadata maps
str -> str, so nested values are JSON strings there).

MCAP keeps no CRC over a metadata record, so every record crn-hil writes carries its own:
``crn:sha256``, the SHA-256 of the record's canonical form (``seal_metadata``). A reader
checks it (``metadata_damage``) before it believes the scenario, seed or policy. Reading
validates every field (types, ranges, no Infinity or NaN), so a crafted record that has
a correct digest is still refused with a one-line error.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field, fields
from typing import Any

from crn_hil import __version__
from crn_hil.errors import RecordingError
from crn_hil.io.log.wire import compact_json
from crn_hil.scenario import Scenario

#: 2: the target path in /truth/geometry; angles off the beam. 3: each node aims its own gate
#: and beam (the pointing in the IQ block and the estimate, with the node's dwell mode and
#: track losses), the CC's state carries no gates, the truth the beam gains; Unix-epoch log
#: times from the scenario's [run] start_time, the Foxglove layout record, /viz/events
FORMAT = "crn-hil-mcap/3"
RUN_METADATA_NAME = "crn-hil.run"
BUS_METADATA_NAME = "crn-hil.bus"  # the bus recorder's report: frames, missing nodes, senders
#: why the bus dropped a node for the rest of a run (``ctl/dropped``, the bus record's
#: ``dropped``), and how the events and ``info`` say it
DROP_REASONS = {"gone": "its liveliness token went", "silent": "silent past the frame timeout"}
TIME_BASE = "Unix epoch ns; frame k logged at start_time_utc + (k + 0.5) * frame_s"


@dataclass(frozen=True)
class RunInfo:
    """Run metadata: written as the MCAP metadata record ``crn-hil.run`` (and on the bus)."""

    run_id: str
    scenario: dict[str, Any]
    seed: int
    trial: int
    policy: str
    params: dict[str, Any]
    crn_hil_version: str
    start_time_utc: str  # the scenario's [run] start_time: frame 0 starts then (no wall clock)
    mode: str = "in-process"
    format: str = FORMAT
    extra: dict[str, Any] = field(default_factory=dict)


_FIELDS = tuple(f.name for f in fields(RunInfo))
RUN_INFO_JSONSCHEMA = {
    "title": "crn_hil.RunInfo",
    "type": "object",
    "properties": {
        "format": {"type": "string"},
        "run_id": {"type": "string"},
        "scenario": {"type": "object"},
        "seed": {"type": "integer"},
        "trial": {"type": "integer"},
        "policy": {"type": "string"},
        "params": {"type": "object"},
        "crn_hil_version": {"type": "string"},
        "start_time_utc": {"type": "string"},
        "mode": {"type": "string"},
        "extra": {"type": "object"},
    },
    "required": [
        "format",
        "run_id",
        "scenario",
        "seed",
        "trial",
        "policy",
        "params",
        "crn_hil_version",
        "start_time_utc",
        "mode",
    ],
}


def run_info_to_dict(info: RunInfo) -> dict[str, Any]:
    return {k: getattr(info, k) for k in _FIELDS}


def run_info_from_dict(d: dict[str, Any]) -> RunInfo:
    """The RunInfo of a JSON object (keys it does not know are left out)."""
    return RunInfo(**{k: d[k] for k in _FIELDS if k in d})


def make_run_info(
    scenario: Scenario,
    seed: int,
    policy: str,
    params: dict[str, Any],
    *,
    trial: int = 0,
    run_id: str | None = None,
    mode: str = "in-process",
) -> RunInfo:
    """The run info of a run; its start time is the scenario's, so it holds no wall clock."""
    return RunInfo(
        run_id=run_id or f"{policy}-s{seed}-t{trial}",
        scenario=scenario.to_dict(),
        seed=seed,
        trial=trial,
        policy=policy,
        params=dict(params),
        crn_hil_version=__version__,
        start_time_utc=scenario.run.start_time,
        mode=mode,
    )


def _js(x: Any) -> str:
    return compact_json(x).decode()


def run_metadata(info: RunInfo) -> dict[str, str]:
    """The ``crn-hil.run`` metadata record (MCAP metadata is str -> str)."""
    return {
        "format": info.format,
        "run_id": info.run_id,
        "scenario": _js(info.scenario),
        "seed": str(info.seed),
        "trial": str(info.trial),
        "policy": info.policy,
        "params": _js(info.params),
        "crn_hil_version": info.crn_hil_version,
        "start_time_utc": info.start_time_utc,
        "mode": info.mode,
        "extra": _js(info.extra),
        "time_base": TIME_BASE,
    }


DIGEST_KEY = "crn:sha256"
_RUN_KEYS = frozenset(
    ("format run_id scenario seed trial policy params crn_hil_version start_time_utc mode "
     "extra time_base").split()
)  # fmt: skip
MAX_SEED = 2**63 - 1


def _digest(name: str, md: dict[str, str]) -> str:
    body = {k: v for k, v in md.items() if k != DIGEST_KEY}
    canon = json.dumps([name, sorted(body.items())], ensure_ascii=False, separators=(",", ":"))
    return hashlib.sha256(canon.encode("utf-8", "surrogatepass")).hexdigest()


def seal_metadata(name: str, md: dict[str, str]) -> dict[str, str]:
    """``md`` with its digest (``crn:sha256``) added: what crn-hil writes."""
    return {**md, DIGEST_KEY: _digest(name, md)}


def metadata_damage(name: str, md: dict[str, str]) -> str | None:
    """Why the metadata record ``name`` cannot be trusted, or None if its digest matches.

    A record with no digest (written before crn-hil stored one) is accepted as unchecked
    unless its keys show the digest key itself was damaged."""
    digest = md.get(DIGEST_KEY)
    if digest is None:
        if name == RUN_METADATA_NAME and not set(md) <= _RUN_KEYS:
            return f"it has keys crn-hil never writes ({', '.join(sorted(set(md) - _RUN_KEYS))})"
        return None
    if digest != _digest(name, md):
        return "its SHA-256 digest does not match its content (bytes changed after writing)"
    return None


def _strict_json(text: str, what: str) -> Any:
    def refuse(const: str) -> None:
        raise ValueError(f"{what} holds {const}, not a finite number")

    return json.loads(text, parse_constant=refuse)


def _whole(md: dict[str, str], key: str, hi: int) -> int:
    text = md[key]
    if not (text.isascii() and text.isdigit()) or len(text) > 20 or int(text) > hi:
        raise ValueError(f"{key} = {text!r}: expected a whole number from 0 to {hi}")
    return int(text)


def _object(md: dict[str, str], key: str, default: str | None = None) -> dict[str, Any]:
    value = _strict_json(md[key] if default is None else md.get(key, default), key)
    if not isinstance(value, dict):
        raise ValueError(f"{key} is {type(value).__name__}, expected a JSON object")
    return value


def run_info_from_metadata(md: dict[str, str]) -> RunInfo:
    """The RunInfo of a ``crn-hil.run`` record, every field checked (RecordingError if not)."""
    try:
        texts = {k: md[k] for k in ("run_id", "policy", "crn_hil_version", "start_time_utc")}
        fmt = md.get("format", FORMAT)
        if fmt != FORMAT:
            raise ValueError(
                f"format {fmt!r}: this crn-hil reads {FORMAT!r}; re-record the run with it"
            )
        info = RunInfo(
            scenario=_object(md, "scenario"),
            seed=_whole(md, "seed", MAX_SEED),
            trial=_whole(md, "trial", 2**31 - 1),
            params=_object(md, "params"),
            mode=md.get("mode", "in-process"),
            format=fmt,
            extra=_object(md, "extra", "{}"),
            **texts,
        )
        _no_infinity(info.params, "params")
    except KeyError as exc:
        raise RecordingError(
            f"the {RUN_METADATA_NAME} metadata record has no {exc}; it was not written by "
            "crn-hil record"
        ) from None
    except (ValueError, RecursionError) as exc:
        raise RecordingError(f"the {RUN_METADATA_NAME} metadata record is invalid: {exc}") from None
    return info


def _no_infinity(value: Any, where: str) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{where} holds {value}, not a finite number")
    if isinstance(value, dict):
        for k, v in value.items():
            _no_infinity(v, f"{where}.{k}")
