"""The curved Earth of the lift: how far a view from the reconstruction's camera runs to a height, and
where a height lies in the camera's frame."""

from __future__ import annotations

from typing import Any

import numpy as np

from skytool.clouds.volume import EARTH_RADIUS_M
from skytool.clouds.volume import distance_to_height as _distance_to_height
from skytool.reconstruct.quality import CAMERA_HEIGHT_M


def distance_to_height(elevation_rad: np.ndarray, height_m: float | np.ndarray, camera_m: float = CAMERA_HEIGHT_M):
    """:func:`skytool.clouds.volume.distance_to_height` from the reconstruction's camera by default."""
    return _distance_to_height(elevation_rad, height_m, camera_m)


def reach(elevation: np.ndarray, height_m: float | np.ndarray) -> np.ndarray:
    """The horizontal distance [m] at which a view at ``elevation`` reaches ``height_m``."""
    return distance_to_height(elevation, height_m) * np.cos(elevation)


def camera_z(height: Any, r2: np.ndarray) -> np.ndarray:
    """The vertical coordinate, from the camera, of points ``height`` above the curved Earth at the
    squared horizontal distance ``r2`` from it."""
    return np.sqrt(np.maximum((EARTH_RADIUS_M + height) ** 2 - r2, 0.0)) - EARTH_RADIUS_M - CAMERA_HEIGHT_M


def height_of(r: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The height above the curved Earth of points at horizontal distance ``r`` and vertical coordinate
    ``z`` from the camera (the inverse of :func:`camera_z`)."""
    return np.sqrt(r**2 + (z + CAMERA_HEIGHT_M + EARTH_RADIUS_M) ** 2) - EARTH_RADIUS_M
