"""The message codec: the .proto and its generated module, bytes of edge cases, schemas."""

from __future__ import annotations

import ast
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from crn_hil.io.log import catalog, codec
from crn_hil.io.log.codec import FrameMetrics
from crn_hil.io.log.wire import ProtoCodec
from crn_hil.messages import Feedback, NodeEstimate, TrackState
from crn_hil.rf.emulator import FrameTruth

REPO = Path(__file__).resolve().parents[1]
PROTO = "crn_hil/io/log/crn_hil.proto"
GENERATED = REPO / "crn_hil/io/log/crn_hil_pb2.py"


def _serialized_file(text: str) -> bytes:
    """The FileDescriptorProto a generated module registers."""
    literal = re.search(r"AddSerializedFile\((b'.*?')\)\n", text, re.S)
    assert literal is not None
    return ast.literal_eval(literal.group(1))


def test_generated_module_is_up_to_date(tmp_path):
    pytest.importorskip("grpc_tools", reason="grpcio-tools (the dev extra) regenerates it")
    subprocess.run(
        [sys.executable, "-m", "grpc_tools.protoc", "-I", ".", f"--python_out={tmp_path}", PROTO],
        cwd=REPO,
        check=True,
    )
    fresh = (tmp_path / "crn_hil/io/log/crn_hil_pb2.py").read_text()
    checked_in = GENERATED.read_text()
    hint = f"regenerate it: python -m grpc_tools.protoc -I . --python_out=. {PROTO}"
    assert _serialized_file(fresh) == _serialized_file(checked_in), f"stale module; {hint}"
    version = re.compile(r"^# Protobuf Python Version: .*$", re.M)
    if version.search(fresh).group() == version.search(checked_in).group():
        assert fresh == checked_in, hint


# Bytes written by the hand-written proto3 codec that protobuf replaced (recordings made
# before must read, and new ones be written, the same): -0.0 kept in plain and repeated
# doubles, NaN present in an optional double, None absent, empty repeated fields left out,
# negative and extreme int64, a packed bool list, unknown metrics in extra_json.
GOLDEN = [
    (
        NodeEstimate(
            frame=-7, node=1, channel=0, detected=False, collided=True, range_m=None,
            radial_velocity_mps=0.0, sin_angle=-0.0, sinr_db=math.nan, post_sinr_db=None,
            range_sigma_m=None, velocity_sigma_mps=None, sin_angle_sigma=None,
            noise_power_w=-0.0, sensed_power_w=(),
        ),
        b"\x08\xf9\xff\xff\xff\xff\xff\xff\xff\xff\x01\x10\x01(\x019\x00\x00\x00\x00\x00\x00"
        b"\x00\x00A\x00\x00\x00\x00\x00\x00\x00\x80I\x00\x00\x00\x00\x00\x00\xf8\x7fq\x00\x00"
        b"\x00\x00\x00\x00\x00\x80",
    ),
    (
        TrackState(
            frame=-(2**63), position_m=(0.0, -0.0), velocity_mps=(), covariance=(math.nan,),
            detections=0,
        ),
        b"\x08\x80\x80\x80\x80\x80\x80\x80\x80\x80\x01\x12\x10\x00\x00\x00\x00\x00\x00\x00\x00"
        b'\x00\x00\x00\x00\x00\x00\x00\x80"\x08\x00\x00\x00\x00\x00\x00\xf8\x7f',
    ),
    (
        FrameTruth(
            frame=0, target_m=np.array([]), target_velocity_mps=np.array([-0.0]),
            ranges_m=np.array([]), sinr=np.zeros((0, 3)), chosen_sinr=np.array([]),
            collided=np.array([True, False, False, True]), beam_gain=np.array([]),
        ),
        b"\x1a\x08\x00\x00\x00\x00\x00\x00\x00\x80*\x02\x00\x03B\x04\x01\x00\x00\x01",
    ),
    (
        FrameMetrics(3, {
            "utility": -0.0, "optimal_utility": 0.0, "regret": math.nan, "feedback_values": -2,
            "collisions": 0, "position_error_m": 1.0, "optimal": (), "channels": [0, 7],
            "sinr_true_db": [], "sinr_est_db": [None, -0.0], "range_error_m": [None],
            "zeta": [1, None],
        }),
        b"\x08\x03\x11\x00\x00\x00\x00\x00\x00\x00\x80!\x00\x00\x00\x00\x00\x00\xf8\x7f(\xfe"
        b"\xff\xff\xff\xff\xff\xff\xff\xff\x019\x00\x00\x00\x00\x00\x00\xf0?Z\x02\x00\x07j\x10"
        b"\x00\x00\x00\x00\x00\x00\xf8\x7f\x00\x00\x00\x00\x00\x00\x00\x80r\x08\x00\x00\x00\x00"
        b'\x00\x00\xf8\x7f\xa2\x01\x11{"zeta":[1,null]}',
    ),
    (Feedback(frame=0, node=0, kind="", values=(), counted=False), b""),
]  # fmt: skip


def _same(a, b) -> bool:
    """Equal field by field; arrays by dtype kind, shape and values; NaN equals NaN."""
    if hasattr(a, "__dataclass_fields__"):
        return type(a) is type(b) and all(_same(getattr(a, f), getattr(b, f)) for f in vars(a))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray):
        return a.dtype.kind == b.dtype.kind and np.array_equal(a, b, equal_nan=True)
    if isinstance(a, list | tuple):
        return type(a) is type(b) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float) and isinstance(b, float):
        return math.copysign(1, a) == math.copysign(1, b) and (a == b or a != a and b != b)
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("msg, data", GOLDEN, ids=lambda x: type(x).__name__)
def test_edge_cases_keep_their_bytes_and_round_trip(msg, data):
    assert codec.encode(msg) == data
    back = codec.decode(codec.schema_name_of(msg), data)
    assert _same(back, msg)


def test_none_and_nan_stay_apart_in_optional_doubles():
    est = GOLDEN[0][0]
    back = codec.decode("crn_hil.NodeEstimate", codec.encode(est))
    assert back.range_m is None and math.isnan(back.sinr_db)
    assert back.radial_velocity_mps == 0.0 and math.copysign(1, back.sin_angle) == -1


def _fresh_class(schema: str):
    """The message class a reader builds from the schema alone (as Foxglove does)."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(codec.schema_def(schema).data)
    (fp,) = fds.file
    assert fp.syntax == "proto3" and fp.name == f"crn_hil/{schema.removeprefix('crn_hil.')}.proto"
    assert all(f.json_name for f in fp.message_type[0].field)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema))


def test_schemas_describe_the_bytes_to_a_fresh_reader():
    for entry in catalog.CATALOG:
        if isinstance(entry.codec, ProtoCodec):
            fields = [f.name for f in _fresh_class(entry.schema).DESCRIPTOR.fields]
            assert fields == [f.name for f in entry.codec.pb_class.DESCRIPTOR.fields]
    for msg, data in GOLDEN:
        parsed = _fresh_class(codec.schema_name_of(msg)).FromString(data)
        assert parsed.SerializeToString() == data
    metrics = _fresh_class("crn_hil.FrameMetrics").FromString(GOLDEN[3][1])
    assert metrics.extra_json == '{"zeta":[1,null]}' and list(metrics.channels) == [0, 7]


def test_every_catalog_class_has_one_schema():
    classes = [e.cls for e in catalog.CATALOG if e.cls is not None]
    assert len(classes) == len(set(classes))
    for e in catalog.CATALOG:
        assert codec.schema_def(e.schema).name == e.schema
