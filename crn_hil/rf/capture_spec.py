"""Which captures become a run's interference tape, as plain data.

A ``CaptureSpec`` names the capture files (a ``.sigmf-meta``, or a ``.sigmf-collection``
standing for its streams; one wideband capture or one per channel) and how the capture maps
onto the run: ``loop`` (replay the capture's frames when the run is longer), ``start_s``
(seconds of capture skipped before the run clock starts) and ``full_scale_dbw`` (an absolute
calibration: the power of a unit-magnitude sample; None = calibrate to the scenario's median
SINR). It is what ``crn-hil record/simulate --interference ...`` and a study file's
``interference = ...`` give; the files are opened by ``crn_hil.app.interference``.

Pure module: no file is touched here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from crn_hil.errors import CaptureError

KEYS = ("captures", "loop", "start_s", "full_scale_dbw")


@dataclass(frozen=True)
class CaptureSpec:
    """Capture files and how they map onto the run (module text)."""

    paths: tuple[str, ...]
    loop: bool = False
    start_s: float = 0.0
    full_scale_dbw: float | None = None

    def __post_init__(self) -> None:
        if not self.paths:
            raise CaptureError("no capture given; name a .sigmf-meta or .sigmf-collection file")
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise CaptureError(f"capture start {self.start_s!r} s: give 0 or more seconds")
        if self.full_scale_dbw is not None and not math.isfinite(self.full_scale_dbw):
            raise CaptureError(f"full-scale power {self.full_scale_dbw!r} dBW: give a number")

    @property
    def reference(self) -> str:
        """How the levels are calibrated: ``median-sinr`` or ``full-scale-dbw``."""
        return "median-sinr" if self.full_scale_dbw is None else "full-scale-dbw"

    def to_dict(self) -> dict[str, Any]:
        return {
            "captures": list(self.paths),
            "loop": self.loop,
            "start_s": self.start_s,
            "full_scale_dbw": self.full_scale_dbw,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CaptureSpec:
        """The spec ``to_dict`` gave (a job's plain data, already checked)."""
        return cls(tuple(d["captures"]), d["loop"], d["start_s"], d["full_scale_dbw"])

    def input_files(self) -> tuple[Path, ...]:
        """The files a run reads for the spec, as far as their names tell (each capture's
        ``.sigmf-meta`` and ``.sigmf-data``; a collection itself): no output may be one."""
        out: list[Path] = []
        for given in map(Path, self.paths):
            if given.suffix in (".sigmf-meta", ".sigmf-data") or not given.suffix:
                base = given.with_suffix("") if given.suffix else given
                out += [base.with_name(base.name + ext) for ext in (".sigmf-meta", ".sigmf-data")]
            out.append(given)
        return tuple(dict.fromkeys(out))

    def relative_to(self, base: Path) -> CaptureSpec:
        """The same spec with relative paths taken from directory ``base``."""
        paths = tuple(p if Path(p).is_absolute() else str(base / p) for p in self.paths)
        return CaptureSpec(paths, self.loop, self.start_s, self.full_scale_dbw)


def spec_from_value(value: Any, where: str) -> CaptureSpec:
    """A spec from a study file's ``interference = ...``: a path, a list of paths, or a
    table with the ``KEYS`` (``captures`` a path or a list). ``where`` names the file."""
    table = value if isinstance(value, dict) else {"captures": value}
    unknown = [k for k in table if k not in KEYS]
    if unknown:
        raise CaptureError(
            f"{where}: unknown key {unknown[0]!r} in interference; allowed: {', '.join(KEYS)}"
        )
    caps = table.get("captures")
    caps = [caps] if isinstance(caps, str) else caps
    if not isinstance(caps, list) or not caps or not all(isinstance(p, str) and p for p in caps):
        raise CaptureError(
            f"{where}: interference = {value!r}: expected a capture path (.sigmf-meta or "
            ".sigmf-collection), a list of them, or a table with captures = [...]"
        )
    loop = table.get("loop", False)
    if not isinstance(loop, bool):
        raise CaptureError(f"{where}: interference loop = {loop!r}: expected true or false")
    start = table.get("start_s", 0.0)
    full = table.get("full_scale_dbw")
    for key, x in (("start_s", start), ("full_scale_dbw", full)):
        if x is not None and (isinstance(x, bool) or not isinstance(x, int | float)):
            raise CaptureError(f"{where}: interference {key} = {x!r}: expected a number")
    try:
        return CaptureSpec(tuple(caps), loop, float(start), None if full is None else float(full))
    except CaptureError as exc:
        raise CaptureError(f"{where}: {exc}") from None
