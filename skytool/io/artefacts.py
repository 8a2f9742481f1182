"""Self-describing NPZ artefacts.

An artefact is an ``.npz`` file whose member ``__skytool__`` holds a JSON header: ``kind``,
``schema_version``, ``skytool_version``, ``command``, ``created_utc``, ``conventions`` and whatever the
stage adds (units, source, metrics...). Arrays are stored without pickling; readers refuse a file of the
wrong kind, a newer schema, or a foreign or truncated file with one line that names it.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from skytool.errors import ArtefactError
from skytool.io.atomic import atomic_path
from skytool.io.jsonout import dumps
from skytool.io.metadata import check_header, provenance

HEADER_KEY = "__skytool__"


def write_npz(
    path: str | os.PathLike[str],
    kind: str,
    arrays: dict[str, np.ndarray],
    **header_fields: Any,
) -> dict[str, Any]:
    """Write ``arrays`` and a header of ``kind`` to ``path`` atomically; return the header."""
    if HEADER_KEY in arrays:
        raise ValueError(f"{HEADER_KEY} is reserved for the header")
    header = provenance(kind, **header_fields)
    payload = {k: np.asarray(v) for k, v in arrays.items()}
    for name, arr in payload.items():
        if arr.dtype == object:
            raise TypeError(f"array {name!r} has dtype object; artefacts store plain arrays only")
    payload[HEADER_KEY] = np.array(dumps(header, sort_keys=True))
    target = Path(path)
    if target.suffix.lower() != ".npz":
        raise ValueError(f"{target}: an artefact file must end in .npz")
    with atomic_path(target) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, **payload)  # type: ignore[arg-type]
    return header


def read_header(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read only the header of an artefact (any kind)."""
    header, _ = _load(path, arrays=False)
    return header


def read_shapes(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The header of an artefact and the shape and dtype of each array, from the arrays' .npy headers
    alone: nothing but the header is decompressed (a 1 MB file can hold a 1 GB array)."""
    header = read_header(path)
    shapes: dict[str, dict[str, Any]] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for member in zf.namelist():
                name = member[:-4] if member.endswith(".npy") else member
                if name == HEADER_KEY:
                    continue
                with zf.open(member) as fh:
                    version = np.lib.format.read_magic(fh)
                    if version == (1, 0):
                        shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
                    else:
                        shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
                shapes[name] = {"shape": list(shape), "dtype": str(dtype)}
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise ArtefactError(f"{path}: not a readable .npz artefact (truncated or foreign: {exc})") from None
    return header, shapes


def read_any(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read an artefact of any kind, without checking the kind; return ``(header, arrays)``."""
    return _load(path, arrays=True)


def read_npz(path: str | os.PathLike[str], kind: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read an artefact of ``kind``; return ``(header, arrays)``."""
    header, arrays = _load(path, arrays=True)
    check_header(header, str(path), kind)
    return header, arrays


def _load(path: str | os.PathLike[str], arrays: bool) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    p = Path(path)
    if not p.is_file():
        raise ArtefactError(f"{p}: no such file")
    try:
        with np.load(p, allow_pickle=False) as data:
            if HEADER_KEY not in data.files:
                raise ArtefactError(f"{p}: not a skytool artefact (no {HEADER_KEY} header)")
            header = json.loads(str(data[HEADER_KEY]))
            if not isinstance(header, dict):
                raise ArtefactError(f"{p}: malformed skytool header")
            out = {k: data[k] for k in data.files if k != HEADER_KEY} if arrays else {}
    except ArtefactError:
        raise
    except ValueError as exc:
        if "pickle" in str(exc):  # numpy's text invites an unsafe load: say what the file is instead
            raise ArtefactError(f"{p}: holds pickled Python objects, which skytool never loads") from None
        raise ArtefactError(f"{p}: not a readable .npz artefact (truncated or foreign: {exc})") from None
    except (zipfile.BadZipFile, EOFError, OSError, json.JSONDecodeError) as exc:
        raise ArtefactError(f"{p}: not a readable .npz artefact (truncated or foreign: {exc})") from None
    return header, out
