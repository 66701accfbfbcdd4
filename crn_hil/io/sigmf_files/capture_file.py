"""Reading SigMF captures (``.sigmf-meta`` + ``.sigmf-data``) as ``CaptureStream``s.

The metadata is checked against the SigMF schema (the ``sigmf`` package's validator), the
dataset's size against the datatype and the metadata, and its SHA-512 against
``core:sha512`` when the metadata has one. The samples are memory-mapped, never loaded: the
channeliser touches only the pages of the pulses it gates, so a capture of many GB costs
what the run reads of it. A ``.sigmf-collection`` stands for its streams (one capture per
channel, for instance).

Supported: complex datatypes ``cf32/cf64/ci32/ci16/ci8/cu32/cu16/cu8`` in either byte order,
one or two channels (``core:num_channels``), one centre frequency for the whole capture,
a Non-Conforming Dataset (``core:dataset``) with a file header on the first segment and
``core:trailing_bytes``. Every other case is a ``CaptureError`` saying what to change.
"""

from __future__ import annotations

import hashlib
import json
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import sigmf.schema
import sigmf.validate

from crn_hil.errors import CaptureError
from crn_hil.files import read_regular
from crn_hil.rf.capture import CaptureStream

META_EXT, DATA_EXT, COLLECTION_EXT = ".sigmf-meta", ".sigmf-data", ".sigmf-collection"
_COMPLEX = re.compile(r"^c(f32|f64|i32|i16|i8|u32|u16|u8)(_le|_be)?$")
_HASH_CHUNK = 8 << 20
MAX_METADATA_BYTES = 256 << 20  # a .sigmf-meta or .sigmf-collection larger than this is refused
# metadata kept in a recording: SigMF key -> name in crn-hil's capture record
_KEPT_GLOBAL = {
    "core:description": "description",
    "core:hw": "hw",
    "core:author": "author",
    "core:recorder": "recorder",
    "core:license": "license",
}


@dataclass(frozen=True, eq=False)
class CaptureFile:
    """An opened capture: its samples as a stream and the metadata worth recording."""

    meta_path: Path
    data_path: Path
    stream: CaptureStream
    info: dict[str, Any] = field(default_factory=dict)


def open_captures(path: str | Path, *, check_sha512: bool = True) -> list[CaptureFile]:
    """A capture (``x.sigmf-meta``, ``x.sigmf-data`` or ``x``) or every stream of a
    ``.sigmf-collection``, opened and checked."""
    p = Path(path)
    if p.suffix == COLLECTION_EXT:
        return [open_capture(m, check_sha512=check_sha512) for m in _collection_streams(p)]
    return [open_capture(p, check_sha512=check_sha512)]


def open_capture(path: str | Path, *, check_sha512: bool = True) -> CaptureFile:
    """One SigMF recording, checked (module text), its samples memory-mapped."""
    meta_path = _meta_path(Path(path))
    meta = _read_metadata(meta_path)
    g = meta["global"]
    datatype = str(g["core:datatype"])
    dtype = component_dtype(datatype, meta_path)
    channels = int(g.get("core:num_channels", 1))
    rate = g.get("core:sample_rate")
    if rate is None:
        raise CaptureError(f"{meta_path} has no core:sample_rate; add it to the global object")
    centre = _centre_hz(meta, meta_path)
    data_path, header, trailing = _dataset(meta, meta_path)
    samples = _sample_count(data_path, header, trailing, dtype, channels, datatype)
    _check_extent(meta, samples, data_path)
    sha = g.get("core:sha512")
    if sha is not None and check_sha512:
        actual = sha512_of(data_path)
        if actual.lower() != str(sha).lower():
            raise CaptureError(
                f"{data_path} does not match the core:sha512 in {meta_path.name} (the file is "
                "damaged or not the one the metadata describes); get an intact copy"
            )
    comps = np.memmap(data_path, dtype=dtype, mode="r", offset=header, shape=(samples, channels, 2))
    stream = CaptureStream(comps, float(rate), centre, name=meta_path.name)
    info: dict[str, Any] = {
        "meta_file": meta_path.name,
        "datatype": datatype,
        "sample_rate_hz": float(rate),
        "frequency_hz": centre,
        "num_channels": channels,
        "samples": samples,
        "duration_s": samples / float(rate),
    }
    dt = meta["captures"][0].get("core:datetime")
    if dt is not None:
        info["datetime"] = str(dt)
    for key, name in _KEPT_GLOBAL.items():
        if key in g:
            info[name] = str(g[key])
    if sha is not None:
        info["sha512"] = str(sha).lower()
        info["sha512_checked"] = check_sha512
    return CaptureFile(meta_path, data_path, stream, info)


def component_dtype(datatype: str, where: Path | str = "capture") -> np.dtype:
    """numpy dtype of one I or Q component of a complex SigMF datatype (``ci16_le`` -> <i2)."""
    m = _COMPLEX.match(datatype)
    if m is None:
        if datatype[:1] == "r":
            raise CaptureError(
                f"{where}: datatype {datatype} is real-valued; the channeliser needs complex "
                "(I/Q) samples: record or convert to a c... datatype such as ci16_le"
            )
        raise CaptureError(
            f"{where}: datatype {datatype!r} is not supported; use one of cf32, cf64, ci32, "
            "ci16, ci8, cu32, cu16, cu8 (with _le or _be above 8 bits)"
        )
    kind, order = m.group(1), m.group(2)
    bits = int(kind[1:])
    if bits > 8 and order is None:
        raise CaptureError(
            f"{where}: datatype {datatype} has no byte order; write {datatype}_le or {datatype}_be"
        )
    endian = "" if bits == 8 else ("<" if order == "_le" else ">")
    return np.dtype(f"{endian}{kind[0]}{bits // 8}")


def sha512_of(path: Path) -> str:
    """Hex SHA-512 of a whole file, read in large chunks."""
    h = hashlib.sha512()
    with open(path, "rb") as f:
        while chunk := f.read(_HASH_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def _meta_path(p: Path) -> Path:
    if p.suffix == DATA_EXT:
        return p.with_suffix(META_EXT)
    if p.suffix == ".sigmf" or p.name.endswith((".sigmf.gz", ".sigmf.xz", ".sigmf.zip")):
        raise CaptureError(
            f"{p} is a SigMF archive; extract it (tar -xf) and give the .sigmf-meta file"
        )
    return p if p.suffix == META_EXT or p.is_file() else p.with_name(p.name + META_EXT)


def _load_json(path: Path, what: str) -> Any:
    # a regular file only (a FIFO would block the reader), of a size metadata can have
    raw = read_regular(path, MAX_METADATA_BYTES, what, CaptureError)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CaptureError(f"cannot read {what} {path}: {exc}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise CaptureError(
            f"{path} is not JSON ({exc.msg}, line {exc.lineno}); expected {what}"
        ) from None


def _read_metadata(meta_path: Path) -> dict[str, Any]:
    meta = _load_json(meta_path, "SigMF metadata")
    if not isinstance(meta, dict) or not isinstance(meta.get("global"), dict):
        raise CaptureError(
            f'{meta_path} is JSON but not SigMF metadata (no "global" object); give the '
            ".sigmf-meta file of a SigMF recording"
        )
    try:
        with warnings.catch_warnings():
            # undeclared extension namespaces are common in the wild and harmless here
            warnings.simplefilter("ignore", DeprecationWarning)
            sigmf.validate.validate(meta, sigmf.schema.get_schema())
    except jsonschema.exceptions.ValidationError as exc:
        where = "/".join(str(x) for x in exc.absolute_path) or "top level"
        raise CaptureError(
            f"{meta_path} is not valid SigMF metadata ({where}: {exc.message.splitlines()[0]})"
        ) from None
    if not meta["captures"]:
        raise CaptureError(f"{meta_path} has no capture segment; add one with core:frequency")
    return meta


def _centre_hz(meta: dict[str, Any], meta_path: Path) -> float:
    freqs = {c.get("core:frequency") for c in meta["captures"]}
    if None in freqs:
        raise CaptureError(
            f"{meta_path}: a capture segment has no core:frequency (the centre frequency); "
            "add it so the channels can be found in the capture"
        )
    if len(freqs) > 1:
        raise CaptureError(
            f"{meta_path} retunes between capture segments ({len(freqs)} frequencies); one "
            "centre frequency per capture is supported: split it into one file per tuning"
        )
    return float(freqs.pop())


def _dataset(meta: dict[str, Any], meta_path: Path) -> tuple[Path, int, int]:
    """(data file, header bytes before the samples, trailing bytes after them)."""
    g, caps = meta["global"], meta["captures"]
    name = g.get("core:dataset")
    data_path = meta_path.parent / name if name else meta_path.with_suffix(DATA_EXT)
    if any(c.get("core:header_bytes", 0) for c in caps[1:]):
        raise CaptureError(
            f"{meta_path}: header bytes inside the dataset (after its first segment) are not "
            "supported; strip them or split the file"
        )
    if g.get("core:metadata_only") and not name:
        raise CaptureError(f"{meta_path} is metadata only (core:metadata_only); it has no samples")
    if not data_path.is_file():
        raise CaptureError(
            f"the dataset {data_path} of {meta_path.name} is missing; put the .sigmf-data "
            "file next to its .sigmf-meta"
        )
    return data_path, int(caps[0].get("core:header_bytes", 0)), int(g.get("core:trailing_bytes", 0))


def _sample_count(
    data_path: Path, header: int, trailing: int, dtype: np.dtype, channels: int, datatype: str
) -> int:
    size = data_path.stat().st_size
    body = size - header - trailing
    per_sample = 2 * dtype.itemsize * channels
    if body <= 0:
        raise CaptureError(
            f"{data_path} holds no samples ({size} bytes, {header} header and {trailing} "
            "trailing); it is empty or cut: get the whole file"
        )
    if body % per_sample:
        raise CaptureError(
            f"{data_path} holds {body} sample bytes, not a whole number of {datatype} samples "
            f"({per_sample} bytes each over {channels} channel(s)): the datatype or "
            "num_channels in the metadata does not match the data"
        )
    return body // per_sample


def _check_extent(meta: dict[str, Any], samples: int, data_path: Path) -> None:
    """The metadata must not refer to samples the dataset lacks (a cut file)."""
    first = int(meta["global"].get("core:offset", 0))
    ends = [int(c["core:sample_start"]) + 1 for c in meta["captures"]]
    ends += [
        int(a["core:sample_start"]) + int(a.get("core:sample_count", 0))
        for a in meta["annotations"]
    ]
    needed = max(ends) - first
    if needed > samples:
        raise CaptureError(
            f"{data_path} is shorter than its metadata says: {samples} samples, but the "
            f"metadata refers to sample {needed - 1}; the file is cut: get the whole file"
        )


def _collection_streams(path: Path) -> list[Path]:
    coll = _load_json(path, "SigMF collection")
    body = coll.get("collection") if isinstance(coll, dict) else None
    streams = body.get("core:streams") if isinstance(body, dict) else None
    if not isinstance(streams, list) or not streams:
        raise CaptureError(
            f"{path} is not a SigMF collection with streams (no collection/core:streams list)"
        )
    metas = []
    for s in streams:
        meta = path.parent / (str(s.get("name", "")) + META_EXT)
        if "hash" in s and meta.is_file() and sha512_of(meta) != str(s["hash"]).lower():
            raise CaptureError(
                f"{meta} does not match its hash in {path.name}: the collection and its "
                "recordings do not belong together"
            )
        metas.append(meta)
    return metas
