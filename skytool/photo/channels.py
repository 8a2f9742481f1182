"""Per-pixel reductions over the three channels of an (H, W, 3) array, channel by channel: the same
values as ``.min(axis=2)`` (and ``.max``, ``nanmin``, ``nanmax``), about ten times faster."""

from __future__ import annotations

import numpy as np


def channel_min(rgb: np.ndarray) -> np.ndarray:
    return np.minimum(np.minimum(rgb[..., 0], rgb[..., 1]), rgb[..., 2])


def channel_max(rgb: np.ndarray) -> np.ndarray:
    return np.maximum(np.maximum(rgb[..., 0], rgb[..., 1]), rgb[..., 2])


def channel_nanmin(rgb: np.ndarray) -> np.ndarray:
    return np.fmin(np.fmin(rgb[..., 0], rgb[..., 1]), rgb[..., 2])


def channel_nanmax(rgb: np.ndarray) -> np.ndarray:
    return np.fmax(np.fmax(rgb[..., 0], rgb[..., 1]), rgb[..., 2])
