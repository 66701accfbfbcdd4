"""Scenario files: the shipped profiles, bounded TOML reading, TOML writing.

``load_scenario(spec)`` reads a profile name (``paper``, ``quick``: the repository's
``recorders/``, installed as ``crn_hil.profiles``) or a path. Only a regular file of at most
``MAX_FILE_BYTES`` is read (a FIFO is refused, not waited on); text that is not UTF-8, not
TOML, nested too deeply or holding an integer of thousands of digits is a one-line error.
``scenario_to_toml`` writes with a TOML serialiser, so no value can add keys or sections.
The same names are reachable as ``crn_hil.scenario.<name>``.
"""

from __future__ import annotations

import importlib.resources
import tomllib
from pathlib import Path
from typing import Any

import tomli_w

from crn_hil.errors import CrnHilError, ScenarioError
from crn_hil.files import read_regular
from crn_hil.scenario import Scenario, scenario_from_dict

MAX_FILE_BYTES = 1 << 20  # a scenario, study or recipe file is a few kB


#: the package the shipped profiles are installed as (the repository's recorders/ directory)
PROFILE_PACKAGE = "crn_hil.profiles"


def shipped_profiles() -> dict[str, Path]:
    """The scenario profiles installed with the package: name -> file (``paper``, ...)."""
    try:
        root = importlib.resources.files(PROFILE_PACKAGE)
    except ModuleNotFoundError:
        raise ScenarioError(
            f"the shipped scenario profiles ({PROFILE_PACKAGE}) are missing from this "
            "installation; reinstall crn-hil (`pip install -e .` again in a checkout)"
        ) from None
    files = sorted(q.name for q in root.iterdir() if q.name.endswith(".toml"))
    return {name.removesuffix(".toml"): Path(str(root / name)) for name in files}


def _is_bare_name(spec: str) -> bool:
    p = Path(spec)
    return len(p.parts) == 1 and p.suffix != ".toml"


def resolve_scenario_path(spec: str) -> Path:
    """A shipped profile for a bare name such as ``paper``; otherwise the path ``spec``.

    A bare name (no directory, no ``.toml``) that names a shipped profile always means the
    profile, whatever files the current directory holds (see :func:`profile_shadows`).
    """
    profiles = shipped_profiles()
    if _is_bare_name(spec) and spec in profiles:
        return profiles[spec]
    p = Path(spec)
    if p.suffix == ".toml" or p.exists():
        return p
    raise ScenarioError(
        f"scenario {spec!r} is neither a file nor a profile name; profiles: " + ", ".join(profiles)
    )


def profile_shadows(spec: str) -> list[Path]:
    """Files the bare profile name ``spec`` could also have meant, but does not.

    ``./NAME``, ``./NAME.toml`` and ``./recorders/NAME.toml`` in the current directory,
    where they exist and differ in content from the shipped profile; empty when ``spec`` is
    a path or not a profile name.
    """
    profiles = shipped_profiles()
    if not _is_bare_name(spec) or spec not in profiles:
        return []
    shipped = profiles[spec]
    out = []
    for cand in (Path(spec), Path(f"{spec}.toml"), Path("recorders") / f"{spec}.toml"):
        if not cand.is_file() or cand.resolve() == shipped.resolve():
            continue
        try:
            same = cand.read_bytes() == shipped.read_bytes()
        except OSError:
            same = False  # unreadable: it may still be what the user meant
        if not same:
            out.append(cand)
    return out


def read_toml(path: Path, what: str, error: type[CrnHilError] = ScenarioError) -> dict[str, Any]:
    """Parse a TOML file; an unreadable or invalid file raises ``error`` naming ``what``.

    Only a regular file (not a FIFO or a device) of at most ``MAX_FILE_BYTES`` is read."""
    raw = read_regular(path, MAX_FILE_BYTES, what, error)
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise error(
            f"{what} {path} is not UTF-8 text (byte {exc.start}); save it as UTF-8"
        ) from None
    except (tomllib.TOMLDecodeError, ValueError) as exc:  # ValueError: an int of 4300+ digits
        raise error(f"{path} is not valid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{path} nests tables or arrays too deeply to be a {what}") from None


def load_scenario(spec: str | Path) -> Scenario:
    """Load a scenario from a TOML file path or a profile name (``paper``, ``quick``, ...)."""
    path = resolve_scenario_path(str(spec))
    return scenario_from_dict(read_toml(path, "scenario file"), name=path.stem)


def scenario_to_toml(s: Scenario) -> str:
    """The resolved scenario as TOML text (every field), written by a TOML serialiser, so
    any name comes back as the same string and cannot add keys or sections."""
    return tomli_w.dumps(s.to_dict())
