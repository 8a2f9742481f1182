"""What every artefact records about itself: kind, schema version, conventions, provenance."""

from __future__ import annotations

import datetime as _dt
import shlex
import sys
from typing import Any

from skytool import __version__
from skytool.errors import ArtefactError

#: Schema version of each artefact kind that this skytool writes and reads.
SCHEMA_VERSIONS: dict[str, int] = {
    "envmap": 1,
    "sky-model": 1,
    "clouds": 2,  # 2: one or more volume parts
    "labels": 1,
    "classifier": 1,
}

#: The frame and mapping conventions, recorded in every artefact so that it explains itself.
CONVENTIONS = (
    "world frame ENU (+x east, +y north, +z up); azimuth clockwise from north; "
    "theta = zenith angle; elevation = 90 deg - theta"
)

_command: str | None = None


def set_command(argv: list[str]) -> None:
    """Record the command line that the artefacts of this process are made by."""
    global _command
    _command = shlex.join(argv)


def current_command() -> str:
    """The command line recorded by :func:`set_command`, or this process's ``sys.argv``."""
    return _command if _command is not None else shlex.join(sys.argv)


def provenance(kind: str, **extra: Any) -> dict[str, Any]:
    """The common header of an artefact of ``kind``: add model-specific fields through ``extra``."""
    if kind not in SCHEMA_VERSIONS:
        raise KeyError(f"unknown artefact kind {kind!r}; known: {', '.join(sorted(SCHEMA_VERSIONS))}")
    header: dict[str, Any] = {
        "kind": kind,
        "schema_version": SCHEMA_VERSIONS[kind],
        "skytool_version": __version__,
        "command": current_command(),
        "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "conventions": CONVENTIONS,
    }
    header.update(extra)
    return header


def check_header(header: dict[str, Any], path: str, kind: str) -> None:
    """Refuse an artefact whose header is not of ``kind`` at a schema version this skytool reads."""
    found = header.get("kind")
    if found is None:
        raise ArtefactError(f"{path}: not a skytool artefact (no skytool kind recorded); expected a {kind}")
    if found != kind:
        raise ArtefactError(f"{path}: is a skytool {found}, expected a {kind}")
    version = header.get("schema_version")
    if version != SCHEMA_VERSIONS[kind]:
        raise ArtefactError(
            f"{path}: {kind} schema version {version!r} is not supported "
            f"(this skytool {__version__} reads version {SCHEMA_VERSIONS[kind]})"
        )
