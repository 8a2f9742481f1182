"""The images of a batch: files, globs and folders expanded, and each image's time.

Times come from skytool metadata (``time``), from EXIF (``DateTimeOriginal`` and, where the camera
wrote it, ``OffsetTimeOriginal``), or from the file name (``name:%Y%m%d_%H%M%S``), in that order for
``auto``; a time without a zone takes ``--timezone``.
"""

from __future__ import annotations

import datetime as dt
import glob
import os
from pathlib import Path

from skytool.errors import ParameterError

#: The image suffixes a folder is searched for.
IMAGE_SUFFIXES = (".exr", ".hdr", ".jpg", ".jpeg", ".png", ".tif", ".tiff")
TIME_SOURCES = ("auto", "metadata", "exif", "none")


def expand_inputs(args: list[str] | tuple[str, ...]) -> list[str]:
    """The image files that ``args`` name: files as given, globs matched, folders' images (not
    recursive), sorted, each once. Nothing matched is an error that names the argument."""
    out: list[str] = []
    for arg in args:
        p = Path(arg)
        if p.is_dir():
            found = sorted(str(f) for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
            if not found:
                raise ParameterError("IMAGES", f"{arg}: a folder with no image ({', '.join(IMAGE_SUFFIXES)})")
            out += found
        elif p.is_file():
            out.append(str(p))
        elif glob.has_magic(arg):
            found = sorted(f for f in glob.glob(arg, recursive=True) if Path(f).is_file())
            if not found:
                raise ParameterError("IMAGES", f"{arg}: no file matches")
            out += found
        else:
            raise ParameterError("IMAGES", f"{arg}: no such file or folder")
    seen: set[str] = set()
    unique = []
    for f in out:
        key = os.path.realpath(f)
        if key not in seen:
            seen.add(key)
            unique.append(f)
    return unique


def parse_time_from(text: str) -> tuple[str, str | None]:
    """``auto``, ``metadata``, ``exif``, ``none`` or ``name:PATTERN`` (a strptime pattern of the stem)."""
    if text.startswith("name:"):
        pattern = text[5:]
        if "%" not in pattern:
            raise ParameterError("time_from", f"{text!r}: name: needs a strptime pattern such as name:%Y%m%d_%H%M%S")
        return "name", pattern
    if text not in TIME_SOURCES:
        raise ParameterError("time_from", f"must be {', '.join(TIME_SOURCES)} or name:PATTERN, got {text!r}")
    return text, None


def timezone_of(text: str | None) -> dt.tzinfo:
    """A zone for times that carry none: ``UTC``, an offset ``+02:00``, or an IANA name."""
    if text is None or text.upper() in ("UTC", "Z"):
        return dt.UTC
    if text[:1] in "+-":
        try:
            return dt.datetime.fromisoformat(f"2000-01-01T00:00{text}").tzinfo or dt.UTC
        except ValueError:
            raise ParameterError("timezone", f"{text!r} is not an offset such as +02:00") from None
    from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

    try:
        return ZoneInfo(text)
    except (ZoneInfoNotFoundError, ValueError):
        raise ParameterError(
            "timezone", f"{text!r} is not a timezone (UTC, +02:00 or a name like Africa/Cairo)"
        ) from None


def _exif_time(path: str, zone: dt.tzinfo) -> dt.datetime | None:
    from skytool.io.exr import read_attribute

    stamp = read_attribute(path, "Exif:DateTimeOriginal") or read_attribute(path, "DateTime")
    if not isinstance(stamp, str):
        return None
    try:
        t = dt.datetime.strptime(stamp.strip(), "%Y:%m:%d %H:%M:%S")
    except ValueError:
        return None
    offset = read_attribute(path, "Exif:OffsetTimeOriginal")
    if isinstance(offset, str) and offset[:1] in "+-":
        try:
            return dt.datetime.fromisoformat(f"{t.isoformat()}{offset.strip()}")
        except ValueError:
            pass
    return t.replace(tzinfo=zone)


def image_time(
    path: str, metadata: dict[str, object], source: str, pattern: str | None, zone: dt.tzinfo
) -> dt.datetime | None:
    """The time an image was taken, from ``source`` (see the module doc), None where it has none."""
    if source == "none":
        return None
    if source == "name":
        assert pattern is not None
        try:
            t = dt.datetime.strptime(Path(path).stem, pattern)
        except ValueError:
            raise ParameterError("time_from", f"{Path(path).name}: the name does not match {pattern!r}") from None
        return t if t.tzinfo is not None else t.replace(tzinfo=zone)
    if source in ("auto", "metadata") and isinstance(metadata.get("time"), str):
        t = dt.datetime.fromisoformat(str(metadata["time"]))
        return t if t.tzinfo is not None else t.replace(tzinfo=zone)
    if source in ("auto", "exif"):
        return _exif_time(path, zone)
    return None
