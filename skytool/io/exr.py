"""EXR and Radiance HDR image I/O through OpenImageIO (the only module that imports it).

Writing: float32 with zip compression by default, optional half float, and every header carries the
artefact's ``skytool:`` attributes. Writes are atomic. Reading accepts ``.exr``, ``.hdr`` and, flagged as
low dynamic range, 8/16-bit PNG, JPEG and TIFF (sRGB-decoded to linear).
"""

from __future__ import annotations

import functools
import json
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import OpenImageIO as oiio

from skytool.errors import ArtefactError, ParameterError, SkytoolError
from skytool.io.atomic import atomic_path
from skytool.io.atomic import named as _named
from skytool.io.jsonout import dumps
from skytool.io.metadata import SCHEMA_VERSIONS, check_header

PREFIX = "skytool:"
JSON_ATTRIBUTE = "skytool:json"
HALF_MAX = 65504.0
HDR_EXTENSIONS = (".exr", ".hdr")
#: OpenImageIO's names of the formats that hold linear HDR values, and the format each suffix promises.
HDR_FORMATS = ("openexr", "hdr")
SUFFIX_FORMATS = {".exr": "openexr", ".hdr": "hdr", ".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg"}
LDR_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff")


@dataclass
class Image:
    """Pixels read from a file, with the file's skytool metadata (empty for a foreign capture)."""

    path: str
    pixels: np.ndarray  # (H, W, C) float32, linear
    channels: list[str]
    metadata: dict[str, Any] = field(default_factory=dict)
    file_format: str = ""
    low_dynamic_range: bool = False

    @property
    def height(self) -> int:
        return int(self.pixels.shape[0])

    @property
    def width(self) -> int:
        return int(self.pixels.shape[1])


def _encode(value: Any) -> str | int | float:
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, (int, float, str)):
        return value
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    return dumps(value, sort_keys=True, default=_json_default)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.integer, np.floating)):
        return value.item()
    raise TypeError(f"cannot record {type(value).__name__} in metadata")


def _decode(value: Any) -> Any:
    if isinstance(value, str) and value[:1] in "{[":
        try:
            return json.loads(value)
        except json.JSONDecodeError:
            return value
    return value


def write_exr(
    path: str | os.PathLike[str],
    pixels: np.ndarray,
    metadata: dict[str, Any],
    *,
    channels: list[str] | None = None,
    half: bool = False,
    clamp_half: bool = False,
    compression: str = "zip",
) -> None:
    """Write ``pixels`` (H, W, C) to an EXR file atomically, with ``skytool:`` attributes.

    Parameters
    ----------
    path
        Target ``.exr`` file.
    pixels
        Linear values, (H, W, C) or (H, W).
    metadata
        Recorded as ``skytool:<key>`` attributes; dicts and lists are stored as JSON strings.
    half
        Store half floats. Values beyond +-65504 raise :class:`ParameterError` unless ``clamp_half``.
    compression
        An OpenEXR compression name; ``zip`` (lossless) by default. DWAA/DWAB are lossy.
    """
    target = Path(path)
    if target.suffix.lower() != ".exr":
        raise ParameterError("output", f"must be an .exr file, got {target.name}")
    data = np.asarray(pixels, dtype=np.float32)
    if data.ndim == 2:
        data = data[:, :, None]
    if data.ndim != 3:
        raise ValueError(f"pixels must be (H, W, C), got shape {data.shape}")
    height, width, nchan = data.shape
    names = channels or (["R", "G", "B", "A"][:nchan] if nchan <= 4 else [f"C{i}" for i in range(nchan)])
    if len(names) != nchan:
        raise ValueError(f"{len(names)} channel names for {nchan} channels")
    if half:
        peak = float(np.nanmax(np.abs(data))) if data.size else 0.0
        if peak > HALF_MAX:
            if not clamp_half:
                raise ParameterError(
                    "half",
                    f"cannot store values up to {peak:.6g} in half float (max {HALF_MAX:g}); "
                    "write float32 (the default) or ask to clamp",
                )
            data = np.clip(data, -HALF_MAX, HALF_MAX)
    data = np.ascontiguousarray(data)
    spec = oiio.ImageSpec(width, height, nchan, oiio.HALF if half else oiio.FLOAT)
    spec.channelnames = tuple(names)
    spec.attribute("compression", compression)
    for key, value in metadata.items():
        spec.attribute(PREFIX + key, _encode(value))
    if metadata:
        # Float attributes are stored as float32 by OpenImageIO; the JSON copy keeps every value exact.
        spec.attribute(JSON_ATTRIBUTE, dumps(metadata, sort_keys=True, default=_json_default))
    with atomic_path(target) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise SkytoolError(f"{target}: cannot create an EXR writer ({_named(oiio.geterror(), tmp, target)})")
        ok = out.open(str(tmp), spec)
        ok = ok and out.write_image(data)
        ok = out.close() and ok
        if not ok:
            raise SkytoolError(f"{target}: writing failed ({_named(out.geterror() or oiio.geterror(), tmp, target)})")


def _srgb_decode(v: np.ndarray) -> np.ndarray:
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4).astype(np.float32)


@functools.cache
def _srgb_table(basetype: Any) -> np.ndarray:
    """:func:`_srgb_decode` of every code of an 8- or 16-bit channel, from the float that OpenImageIO
    makes of each code (so a frame decoded through the table is the same, bit for bit, as one read as
    float and decoded)."""
    dtype, levels = (np.uint8, 256) if basetype == oiio.UINT8 else (np.uint16, 65536)
    buf = oiio.ImageBuf(oiio.ImageSpec(levels, 1, 1, basetype))
    buf.set_pixels(oiio.ROI(0, levels, 0, 1, 0, 1, 0, 1), np.arange(levels, dtype=dtype).reshape(1, levels, 1))
    table = _srgb_decode(np.asarray(buf.get_pixels(oiio.FLOAT), dtype=np.float32).ravel())
    table.flags.writeable = False
    return table


def read_image(
    path: str | os.PathLike[str],
    *,
    expected_kind: str | None = None,
    allow_nonfinite: bool = False,
) -> Image:
    """Read an EXR/HDR (or 8/16-bit LDR) image as linear float32 (H, W, C).

    Parameters
    ----------
    expected_kind
        If given, the file must be a skytool artefact of this kind at a supported schema version.
    allow_nonfinite
        By default a file holding NaN or Inf values is refused with a message that counts them; with
        ``True`` they are returned as they are, for the caller to mask.
    """
    p = Path(path)
    if not p.is_file():
        raise ArtefactError(f"{p}: no such file")
    ext = p.suffix.lower()
    if ext not in HDR_EXTENSIONS + LDR_EXTENSIONS:
        raise ArtefactError(f"{p}: unsupported image type {ext or '(none)'}; expected .exr or .hdr")
    inp = oiio.ImageInput.open(str(p))
    if inp is None:
        raise ArtefactError(f"{p}: not a readable image ({_oiio_error()})")
    try:
        spec = inp.spec()
        fmt = inp.format_name()
        basetype = spec.format.basetype
        # The content decides, not the suffix: a PNG renamed .exr is still 8-bit sRGB.
        ldr = basetype in (oiio.UINT8, oiio.UINT16) and fmt not in HDR_FORMATS
        # 8/16-bit codes are read as they are and decoded through a table.
        pixels = inp.read_image(0, 0, 0, spec.nchannels, basetype if ldr else oiio.FLOAT)
        if pixels is None:
            raise ArtefactError(f"{p}: truncated or corrupt image data ({_oiio_error(inp)})")
        metadata = _metadata(spec, p)
    except (UnicodeDecodeError, ValueError, TypeError, RuntimeError) as exc:  # corrupt attributes
        raise ArtefactError(f"{p}: corrupt image metadata ({_one_line(str(exc))[:160]})") from None
    finally:
        inp.close()
    arr = np.take(_srgb_table(basetype), pixels.astype(np.intp)) if ldr else np.asarray(pixels, dtype=np.float32)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    expected = SUFFIX_FORMATS.get(ext)
    if expected is not None and fmt != expected:
        warnings.warn(f"{p}: holds a {fmt} image, not what its {ext} name says; read as {fmt}", stacklevel=2)
    image = Image(str(p), arr, list(spec.channelnames), metadata, fmt, ldr)
    if expected_kind is not None:
        check_header(metadata, str(p), expected_kind)
    elif "kind" in metadata or "schema_version" in metadata:
        kind = metadata.get("kind")
        if kind not in SCHEMA_VERSIONS:
            raise ArtefactError(f"{p}: a skytool file of unknown kind {kind!r}")
        check_header(metadata, str(p), str(kind))
    if not allow_nonfinite:
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        if bad:
            raise ArtefactError(f"{p}: {bad} pixel values are NaN or Inf; expected finite radiance")
    return image


def _metadata(spec: Any, p: Path) -> dict[str, Any]:
    """The skytool fields of an image header."""
    metadata = {
        a.name[len(PREFIX) :]: _decode(a.value)
        for a in spec.extra_attribs
        if a.name.startswith(PREFIX) and a.name != JSON_ATTRIBUTE
    }
    exact = spec.getattribute(JSON_ATTRIBUTE)
    if isinstance(exact, str):
        try:
            metadata.update(json.loads(exact))
        except json.JSONDecodeError:
            raise ArtefactError(f"{p}: malformed {JSON_ATTRIBUTE} metadata") from None
    return metadata


def read_metadata(path: str | os.PathLike[str]) -> dict[str, Any]:
    """An image's skytool metadata, from its header alone (the pixels are not read)."""
    p = Path(path)
    inp = oiio.ImageInput.open(str(p)) if p.is_file() else None
    if inp is None:
        raise ArtefactError(f"{p}: not a readable image ({_oiio_error()})" if p.is_file() else f"{p}: no such file")
    try:
        return _metadata(inp.spec(), p)
    except (UnicodeDecodeError, ValueError, TypeError, RuntimeError) as exc:
        raise ArtefactError(f"{p}: corrupt image metadata ({_one_line(str(exc))[:160]})") from None
    finally:
        inp.close()


def _oiio_error(source: Any = None) -> str:
    """OpenImageIO's last error as one line; its text can itself be undecodable bytes of a corrupt file."""
    try:
        return _one_line((source or oiio).geterror())
    except UnicodeDecodeError:
        return "corrupt data"


def _one_line(text: str) -> str:
    text = " ".join(str(text).split())
    return text or "unknown error"


def read_attribute(path: str | os.PathLike[str], name: str) -> Any:
    """One attribute of an image's header (an EXIF tag such as ``Exif:DateTimeOriginal``), or None;
    the pixels are not read."""
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        return None
    try:
        return inp.spec().getattribute(name)
    finally:
        inp.close()
