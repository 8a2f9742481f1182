"""Strict JSON: NaN and infinities, which JSON does not have, are written as null."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from skytool.io.atomic import atomic_path


def finite(value: Any) -> Any:
    """``value`` with every non-finite float (and numpy scalar or array) turned into JSON-ready values."""
    if isinstance(value, dict):
        return {str(k): finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite(v) for v in value]
    if isinstance(value, np.ndarray):
        return finite(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dumps(value: Any, **kwargs: Any) -> str:
    """``json.dumps`` that never writes NaN or Infinity (they become null); other objects as ``str``."""
    kwargs.setdefault("default", str)
    return json.dumps(finite(value), allow_nan=False, **kwargs)


def write_json(path: str | Path, value: Any, indent: int | None = 2) -> None:
    """Write ``value`` as strict JSON to ``path``, atomically."""
    with atomic_path(path) as tmp:
        Path(tmp).write_text(dumps(value, indent=indent) + "\n")
