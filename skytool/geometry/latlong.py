"""Equirectangular (lat-long) mapping: W = 2H, row 0 at the zenith, left edge north, centre south."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from skytool.errors import ParameterError

#: The lat-long convention, recorded in every lat-long artefact.
LATLONG_CONVENTION = (
    "lat-long, W = 2H, row 0 at the zenith, pixel centre theta = (r+0.5)/H*pi, "
    "phi = (c+0.5)/W*2pi; left edge north, W/4 east, centre south"
)


@dataclass(frozen=True)
class LatLong:
    """Lat-long image of ``width`` x ``width // 2`` pixels.

    Pixel (c, r) has its centre at theta = (r + 0.5)/H pi and phi = (c + 0.5)/W 2 pi; phi = 0 is north and
    increases clockwise (east at W/4).
    """

    width: int
    name: str = "latlong"
    #: Azimuth [deg, clockwise from north] of the left edge (``--rotation``): 0 puts north there.
    rotation_deg: float = 0.0

    def __post_init__(self) -> None:
        if self.width < 2 or self.width % 2:
            raise ParameterError("width", f"must be an even number of pixels >= 2, got {self.width}")
        if not np.isfinite(self.rotation_deg):
            raise ParameterError("rotation", f"must be a finite angle [deg], got {self.rotation_deg}")

    @property
    def height(self) -> int:
        return self.width // 2

    def angles(self, dx: float = 0.5, dy: float = 0.5) -> tuple[np.ndarray, np.ndarray, None]:
        rows = (np.arange(self.height, dtype=np.float64) + dy) / self.height * np.pi
        cols = (np.arange(self.width, dtype=np.float64) + dx) / self.width * (2.0 * np.pi)
        if self.rotation_deg:
            cols = np.mod(cols + np.radians(self.rotation_deg), 2.0 * np.pi)
        return rows[:, None], cols[None, :], None

    def pixel_of(self, theta: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        theta = np.asarray(theta, dtype=np.float64)
        phi = np.asarray(phi, dtype=np.float64) - np.radians(self.rotation_deg)
        x = np.mod(phi, 2.0 * np.pi) / (2.0 * np.pi) * self.width
        y = theta / np.pi * self.height
        inside = (theta >= 0.0) & (theta <= np.pi)
        return np.minimum(x, np.nextafter(self.width, 0)), np.minimum(y, np.nextafter(self.height, 0)), inside

    def solid_angles(self) -> np.ndarray:
        edges = np.cos(np.arange(self.height + 1, dtype=np.float64) / self.height * np.pi)
        return ((edges[:-1] - edges[1:]) * (2.0 * np.pi / self.width))[:, None]

    def solid_angle_density(self, dx: float, dy: float) -> np.ndarray:
        theta, _, _ = self.angles(dx, dy)
        return np.sin(theta) * (np.pi / self.height) * (2.0 * np.pi / self.width)

    def describe(self) -> dict[str, Any]:
        out: dict[str, Any] = {"projection": "latlong", "mapping": LATLONG_CONVENTION}
        if self.rotation_deg:
            out["latlong_rotation_deg"] = float(self.rotation_deg)
            out["mapping"] = LATLONG_CONVENTION.replace(
                "left edge north", f"left edge at azimuth {self.rotation_deg:g} deg"
            )
        return out
