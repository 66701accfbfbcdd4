"""Property-based tests (hypothesis) of everything that parses a file or a recorded value.

Properties: the scenario loader either returns a valid scenario (which writes back to
TOML and loads to the same scenario) or raises ScenarioError; the MCAP entry points
(``open_run_log`` + ``scan``, ``recover``, a replay) on a mutated recording either work
or raise a CrnHilError: no other exception, no hang, nothing written but a valid file.
Bounded for CI: a fixed number of examples, derandomized (the same cases every run), no
example database.
"""

from __future__ import annotations

import json
import math
import struct
import tomllib
from pathlib import Path

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from crn_hil.app.replay import plan_replay, run_plan
from crn_hil.errors import CrnHilError, ScenarioError
from crn_hil.io.log.parse import layout
from crn_hil.io.log.reader import open_run_log
from crn_hil.io.log.recover import recover
from crn_hil.scenario import SECTIONS, Scenario, scenario_from_dict
from crn_hil.scenario_files import load_scenario

BASE = Path(__file__).parent / "corpus" / "mcap" / "base.mcap"
QUICK = Path(__file__).parents[1] / "recorders" / "quick.toml"


def fuzz(examples: int):
    return settings(
        max_examples=examples,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


# -- scenarios -------------------------------------------------------------------------------
_KEYS = sorted({f for cls in SECTIONS.values() for f in cls.__dataclass_fields__} | {"x"})
_scalars = st.one_of(
    st.booleans(),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
)
_values = st.recursive(_scalars, lambda v: st.lists(v, max_size=3), max_leaves=6)
_section = st.dictionaries(st.sampled_from(_KEYS), _values, max_size=5)
_document = st.dictionaries(
    st.sampled_from([*SECTIONS, "name", "other"]),
    st.one_of(_section, _values),
    max_size=5,
)


def _valid_or_scenario_error(load) -> Scenario | None:
    try:
        return load()
    except ScenarioError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 400
        return None


def _round_trips(s: Scenario, work: Path) -> None:
    path = work / "back.toml"
    path.write_text(tomli_w.dumps(tomllib.loads(_to_toml(s))))
    back = load_scenario(path)
    assert back.to_dict() == {**s.to_dict(), "name": back.name}


def _to_toml(s: Scenario) -> str:
    from crn_hil.scenario_files import scenario_to_toml

    return scenario_to_toml(s)


@fuzz(300)
@given(doc=_document)
def test_scenario_documents_load_or_are_refused(doc, work):
    path = work / "fuzz.toml"
    try:
        path.write_text(tomli_w.dumps(doc))
    except (TypeError, ValueError):  # not representable in TOML (e.g. a list of tables)
        return
    s = _valid_or_scenario_error(lambda: load_scenario(path))
    if s is not None:
        _round_trips(s, work)


_ops = st.sampled_from(["set", "insert", "delete"])
_edit = st.tuples(st.integers(0, 400), _ops, st.binary(min_size=1, max_size=4))


@fuzz(300)
@given(edits=st.lists(_edit, min_size=1, max_size=6))
def test_mutated_scenario_files_load_or_are_refused(edits, work):
    data = bytearray(QUICK.read_bytes())
    for pos, op, chunk in edits:
        pos = min(pos, len(data))
        if op == "set":
            data[pos : pos + len(chunk)] = chunk
        elif op == "insert":
            data[pos:pos] = chunk
        else:
            del data[pos : pos + len(chunk)]
    path = work / "mutated.toml"
    path.write_bytes(bytes(data))
    s = _valid_or_scenario_error(lambda: load_scenario(path))
    if s is not None:
        _round_trips(s, work)


_json = st.recursive(
    st.one_of(st.none(), _scalars), lambda v: st.lists(v, max_size=3) | st.dictionaries(
        st.sampled_from([*SECTIONS, *_KEYS]), v, max_size=4), max_leaves=10,
)  # fmt: skip


@fuzz(300)
@given(doc=_json)
def test_recorded_scenario_values_load_or_are_refused(doc):
    """What a recording's metadata can hold (JSON, e.g. Infinity or a list)."""
    s = _valid_or_scenario_error(lambda: scenario_from_dict(doc))
    if s is not None:
        assert all(
            math.isfinite(v) for sec in s.to_dict().values() if isinstance(sec, dict)
            for v in sec.values() if isinstance(v, float)
        )  # fmt: skip
        json.dumps(s.to_dict(), allow_nan=False)


# -- recordings ------------------------------------------------------------------------------
_BASE = BASE.read_bytes()
_LENGTHS = [pos + 1 for _, pos, _ in layout(_BASE)]  # length fields: where damage hurts most
_damage = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, len(_BASE) - 1), st.integers(0, 7)),
    st.tuples(st.just("length"), st.sampled_from(_LENGTHS), st.integers(0, 2**64 - 1)),
    st.tuples(st.just("cut"), st.integers(8, len(_BASE)), st.just(0)),
    st.tuples(st.just("zeros"), st.integers(8, len(_BASE)), st.integers(1, 4096)),
)


def _damaged(damage: list[tuple[str, int, int]]) -> bytes:
    data = bytearray(_BASE)
    for kind, pos, arg in damage:
        pos = min(pos, len(data) - 1)
        if kind == "flip":
            data[pos] ^= 1 << arg
        elif kind == "length" and pos + 8 <= len(data):
            data[pos : pos + 8] = struct.pack("<Q", arg)
        elif kind == "cut":
            del data[pos:]
        elif kind == "zeros":
            data[pos:pos] = bytes(arg)
    return bytes(data)


def _either(call):
    try:
        return call()
    except CrnHilError as exc:
        assert "\n" not in str(exc)
        return None


@fuzz(150)
@given(damage=st.lists(_damage, min_size=1, max_size=3))
def test_damaged_recordings_are_read_or_refused(damage, work):
    src, dst = work / "damaged.mcap", work / "recovered.mcap"
    src.write_bytes(_damaged(damage))
    log = _either(lambda: open_run_log(src, check_metadata=False))
    if log is None:
        return
    integ = log.scan()
    assert integ.messages <= 33 and (not integ.complete or integ.file_bytes == len(_BASE))
    done = _either(lambda: recover(src, dst, force=True))
    if done is not None:
        back = open_run_log(dst, check_metadata=False).scan()
        assert back.error is None and not back.skipped and back.messages == done.messages


@fuzz(60)
@given(damage=st.lists(_damage, min_size=1, max_size=2))
def test_damaged_recordings_replay_or_are_refused(damage, work):
    src = work / "replayed.mcap"
    src.write_bytes(_damaged(damage))
    plan = _either(lambda: plan_replay(src, "random", frames=2, out=work / "o.mcap", force=True))
    if plan is not None:
        results = _either(lambda: run_plan(plan))
        if results is not None:
            assert open_run_log(work / "o.mcap").scan().complete
