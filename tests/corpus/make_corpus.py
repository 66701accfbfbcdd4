"""Make the corpus of damaged and crafted inputs in this directory (deterministic bytes).

    python tests/corpus/make_corpus.py

Writes ``mcap/*.mcap`` (a tiny valid recording and variants of it: cut, bits flipped in
the metadata, in a chunk and in a record header, a damaged zstd frame, a decompression
bomb, zeros after a valid start, unknown opcodes, and metadata crafted with a correct
digest but invalid fields) and ``scenario/*.toml`` (numbers too large, non-UTF-8, deep
nesting, an extreme calibration, a calibration too large for memory, a name that would
inject a section). ``tests/test_file_safety.py`` runs every command on every file.
"""

from __future__ import annotations

import io
import struct
import sys
from pathlib import Path

import zstandard
from mcap.records import Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from crn_hil.io.log.frame_writer import FrameLogger  # noqa: E402
from crn_hil.io.log.parse import MAGIC, RecordScanner, layout  # noqa: E402
from crn_hil.io.log.run_info import (  # noqa: E402
    BUS_METADATA_NAME,
    RUN_METADATA_NAME,
    make_run_info,
    run_metadata,
    seal_metadata,
)
from crn_hil.io.log.writer import RunLogWriter  # noqa: E402
from crn_hil.rf.geometry import make_geometry  # noqa: E402
from crn_hil.run.engine import run_trial  # noqa: E402
from crn_hil.scenario import scenario_from_dict  # noqa: E402

TINY = {
    "name": "tiny",
    "network": {"nodes": 2, "area_m": 1000.0},
    "channels": {"count": 2},
    "radar": {"frame_pulses": 4, "dwell_pulses": 2, "pulse_s": 1e-7, "gate_samples": 8},
    "detection": {"listen_samples": 8, "reference_cells": 2, "guard_cells": 1},
    "interference": {"calibration_frames": 4, "bursty_channels": 0},
    "run": {"frames": 4},
}


def tiny_recording(path: Path) -> None:
    scenario = scenario_from_dict(TINY)
    info = make_run_info(scenario, 1, "random", {})
    with RunLogWriter(path, chunk_size=1024, force=True) as w:
        w.start(info)
        logger = FrameLogger(w, scenario, make_geometry(scenario, 1), views_on=False)
        run_trial(scenario, "random", 1, observer=logger)


def flipped(data: bytes, offset: int, bit: int = 0) -> bytes:
    b = bytearray(data)
    b[offset] ^= 1 << bit
    return bytes(b)


def rewrite(base: bytes, metadata: dict[str, dict[str, str]], bad_schema: bool = False) -> bytes:
    """``base`` re-written with other metadata (sealed with a correct digest)."""
    scanner = RecordScanner(io.BytesIO(base), len(base))
    out = io.BytesIO()
    w = Writer(out, chunk_size=1024, compression=CompressionType.ZSTD, enable_data_crcs=True)
    w.start(profile="", library="crn-hil corpus")
    for name, md in metadata.items():
        w.add_metadata(name, seal_metadata(name, md))
    first = True
    for rec, _ in scanner:
        if isinstance(rec, Schema):
            w.register_schema(rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel):
            sid = 99 if bad_schema and first else rec.schema_id
            first = False
            w.register_channel(rec.topic, rec.message_encoding, sid, dict(rec.metadata))
        elif isinstance(rec, Message):
            w.add_message(rec.channel_id, rec.log_time, rec.data, rec.publish_time, rec.sequence)
        elif isinstance(rec, Metadata) and rec.name not in metadata:
            w.add_metadata(rec.name, dict(rec.metadata))
    w.finish()
    return out.getvalue()


def bomb(base: bytes, claimed: int = 255 << 20) -> bytes:
    """``base`` cut after its metadata, then one chunk that inflates to ``claimed`` zeros."""
    meta_end = next(p + 9 + n for op, p, n in layout(base) if op == 0x0C)
    cobj = zstandard.ZstdCompressor(level=19).compressobj(size=claimed)
    zeros = bytes(1 << 20)
    data = b"".join(cobj.compress(zeros) for _ in range(claimed >> 20)) + cobj.flush()
    body = struct.pack("<QQQI", 0, 0, claimed, 0) + struct.pack("<I", 4) + b"zstd"
    body += struct.pack("<Q", len(data)) + data
    return base[:meta_end] + struct.pack("<BQ", 0x06, len(body)) + body


def mcap_corpus(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    base_path = out / "base.mcap"
    tiny_recording(base_path)
    base = base_path.read_bytes()
    recs = layout(base)
    meta = next((p, n) for op, p, n in recs if op == 0x0C)
    chunks = [(p, n) for op, p, n in recs if op == 0x06]
    mid = chunks[len(chunks) // 2]
    files = {
        "cut-mid-chunk.mcap": base[: mid[0] + mid[1] // 2],
        "cut-after-header.mcap": base[: recs[1][1]],
        "flip-metadata.mcap": flipped(base, meta[0] + meta[1] // 2, 1),
        "flip-metadata-length.mcap": flipped(base, meta[0] + 9 + 1, 6),  # its name's length
        "flip-chunk-data.mcap": flipped(base, mid[0] + mid[1] - 20, 3),
        "flip-chunk-length.mcap": flipped(base, mid[0] + 5, 2),
        "flip-chunk-opcode.mcap": flipped(base, mid[0], 4),
        "zstd-header.mcap": flipped(base, mid[0] + 9 + 36 + 8, 0),  # the zstd frame magic
        "bomb.mcap": bomb(base),
        "zeros-after-start.mcap": base[: chunks[0][0]] + bytes(8 << 10),
        "opcode-ff.mcap": base[: chunks[0][0]] + b"\xff" + bytes(8) + base[chunks[0][0] :],
        "empty.mcap": b"",
        "not-mcap.mcap": b"hello, this is not a recording\n",
        "magic-only.mcap": MAGIC,
    }
    scenario = scenario_from_dict(TINY)
    md = run_metadata(make_run_info(scenario, 1, "random", {}))
    crafted = {
        "scenario-not-object": {**md, "scenario": "[1, 2]"},
        "scenario-invalid": {**md, "scenario": '{"network": {"nodes": 1e400}}'},
        "seed-negative": {**md, "seed": "-1"},
        "params-list": {**md, "params": "[1,2]"},
        "params-infinity": {**md, "policy": "h-etp", "params": '{"feedback_period": Infinity}'},
        "run-id-ansi": {**md, "run_id": "\x1b[2J\x1b[31mowned\x1b[0m\r"},
        "format-other": {**md, "format": "something/9"},
    }
    for name, run_md in crafted.items():
        files[f"meta-{name}.mcap"] = rewrite(base, {RUN_METADATA_NAME: run_md})
    bus = {"frames_recorded": "4", "frames_expected": "4", "missing": '{"0": "x"}',
           "late_frames": "0", "senders": "{}", "interrupted": ""}  # fmt: skip
    files["meta-bus-missing.mcap"] = rewrite(base, {RUN_METADATA_NAME: md, BUS_METADATA_NAME: bus})
    files["unknown-schema-id.mcap"] = rewrite(base, {RUN_METADATA_NAME: md}, bad_schema=True)
    for name, data in files.items():
        (out / name).write_bytes(data)


SCENARIOS = {
    "overflow.toml": "[target]\nrcs_m2 = 1" + "0" * 400 + "\n",
    "deep-nesting.toml": "x = " + "[" * 5000 + "]" * 5000 + "\n",
    "extreme-calibration.toml": "[radar]\ntx_power_dbw = 90.0\ngain_db = 60.0\n[target]\n"
    "rcs_m2 = 1e6\n[interference]\nmedian_sinr_db = -30.0\n[run]\nframes = 2\n",
    "calibration-memory.toml": "[network]\nnodes = 32\n[channels]\ncount = 64\n"
    "[interference]\ncalibration_frames = 1000000\n",
    "name-injection.toml": "name = 'x\"\\n[evil]\\nkey = 1\\n#'\n",
    "name-control.toml": 'name = "\\u001b[2Jquick"\n',
    "nan.toml": "[target]\nrcs_m2 = nan\n",
    "wrong-type.toml": '[network]\nnodes = "five"\n',
    "not-a-table.toml": "network = 3\n",
}


def scenario_corpus(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name, text in SCENARIOS.items():
        (out / name).write_text(text, encoding="utf-8")
    (out / "not-utf8.toml").write_bytes(b"[network]\nnodes = 3 # \xff\xfe\n")


if __name__ == "__main__":
    mcap_corpus(HERE / "mcap")
    scenario_corpus(HERE / "scenario")
    sizes = sorted(p.stat().st_size for p in HERE.glob("*/*"))
    print(f"{len(sizes)} files, largest {sizes[-1]} bytes")
