"""Hemispherical fisheye mappings, as whole-sky cameras record them.

A pixel at distance ``rho`` from the image centre ``(cx, cy)`` sees the zenith angle theta with

* equidistant: ``rho / R = theta / (pi/2)``;
* equisolid (equal area): ``rho / R = sin(theta/2) / sin(pi/4)``;

where ``R`` is the radius of the horizon circle [px]. ``rotation_deg`` is the image angle, clockwise
from image-up, at which north lies. Without ``flip_east_west`` the image is as seen looking up at the
sky (north up, east on the left); with it, as on a map (east on the right).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from skytool.errors import ParameterError

MAPPINGS = ("equidistant", "equisolid")
_SUBSAMPLES = 4


def wrap_two_pi(phi: np.ndarray) -> np.ndarray:
    """``np.mod(phi, 2 pi)`` at a third of its cost where every angle lies in [-2 pi, 4 pi) (an azimuth
    offset by a rotation): there one exact subtraction or rounded addition gives the same value, bit
    for bit, except that a tiny negative angle comes out 0 where ``np.mod`` rounds it up to 2 pi."""
    two_pi = 2.0 * np.pi
    lo, hi = float(phi.min(initial=0.0)), float(phi.max(initial=0.0))
    if lo < -two_pi or hi >= 2.0 * two_pi:
        return np.mod(phi, two_pi)
    out = np.where(phi < 0.0, phi + two_pi, phi)
    return np.where(out >= two_pi, out - two_pi, out)


@functools.lru_cache(maxsize=4)
def _solid_angles(fisheye: Fisheye) -> np.ndarray:
    """Centre density x 1 px inside the circle; pixels the horizon circle cuts are integrated 4x4."""
    x, y = fisheye._offsets(0.5, 0.5)
    r = np.sqrt(x * x + y * y)
    total = fisheye._radial_density(r)
    iy, ix = np.nonzero(np.abs(r - fisheye.horizon_radius) < 0.75)
    xr, yr = x[0, ix], y[iy, 0]
    n = _SUBSAMPLES
    acc = np.zeros(xr.size)
    for i in range(n):
        for j in range(n):
            acc += fisheye._density(xr + (i + 0.5) / n - 0.5, yr + (j + 0.5) / n - 0.5)
    total[iy, ix] = acc / (n * n)
    total.setflags(write=False)
    return total


@dataclass(frozen=True)
class Fisheye:
    """A fisheye image of ``width`` x ``height`` pixels covering the upper hemisphere.

    By default the horizon circle is centred and touches the shorter side.
    """

    width: int
    height: int
    mapping: str = "equidistant"
    cx: float | None = None
    cy: float | None = None
    radius: float | None = None
    rotation_deg: float = 0.0
    flip_east_west: bool = False
    name: str = "fisheye"

    def __post_init__(self) -> None:
        if self.mapping not in MAPPINGS:
            raise ParameterError("fisheye_mapping", f"must be one of {', '.join(MAPPINGS)}, got {self.mapping!r}")
        if self.width < 1 or self.height < 1:
            raise ParameterError("width", f"must be at least 1 pixel, got {self.width}x{self.height}")
        for param, value in (("fisheye_radius", self.radius), ("fisheye_cx", self.cx), ("fisheye_cy", self.cy)):
            if value is not None and not math.isfinite(value):
                raise ParameterError(param, f"must be a finite number of pixels, got {value}")
        if self.radius is not None and not self.radius > 0:
            raise ParameterError("fisheye_radius", f"must be positive, got {self.radius}")
        if not math.isfinite(self.rotation_deg):
            raise ParameterError("fisheye_rotation", f"must be a finite angle [deg], got {self.rotation_deg}")

    @property
    def shape(self) -> tuple[int, int]:
        return self.height, self.width

    @property
    def centre(self) -> tuple[float, float]:
        h, w = self.shape
        return (w / 2.0 if self.cx is None else self.cx), (h / 2.0 if self.cy is None else self.cy)

    @property
    def horizon_radius(self) -> float:
        h, w = self.shape
        return min(h, w) / 2.0 if self.radius is None else float(self.radius)

    # -- the radial mapping ---------------------------------------------------------------------
    def _rho(self, theta: np.ndarray) -> np.ndarray:
        if self.mapping == "equidistant":
            return theta / (np.pi / 2.0)
        return np.sin(theta / 2.0) / np.sin(np.pi / 4.0)

    def _theta(self, rho: np.ndarray) -> np.ndarray:
        if self.mapping == "equidistant":
            return rho * (np.pi / 2.0)
        return 2.0 * np.arcsin(np.clip(rho * np.sin(np.pi / 4.0), 0.0, 1.0))

    def _offsets(self, dx: float, dy: float) -> tuple[np.ndarray, np.ndarray]:
        """Offsets [px] of the pixel positions (dx, dy within each pixel) from the centre, as an open
        grid: x of shape (1, W), y of shape (H, 1) (arithmetic on both broadcasts to (H, W))."""
        h, w = self.shape
        cx, cy = self.centre
        return np.arange(w, dtype=np.float64)[None, :] + dx - cx, np.arange(h, dtype=np.float64)[:, None] + dy - cy

    def angles(self, dx: float = 0.5, dy: float = 0.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x, y = self._offsets(dx, dy)
        rho = np.sqrt(x * x + y * y) / self.horizon_radius
        valid = rho <= 1.0
        theta = self._theta(np.minimum(rho, 1.0))
        alpha = np.arctan2(x, -y)  # clockwise from image-up
        rot = np.radians(self.rotation_deg)
        phi = alpha - rot if self.flip_east_west else rot - alpha
        return theta, wrap_two_pi(phi), valid

    def pixel_of(self, theta: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        theta = np.asarray(theta, dtype=np.float64)
        phi = np.asarray(phi, dtype=np.float64)
        rot = np.radians(self.rotation_deg)
        alpha = rot + phi if self.flip_east_west else rot - phi
        r = self._rho(np.clip(theta, 0.0, np.pi / 2.0)) * self.horizon_radius
        cx, cy = self.centre
        x = cx + r * np.sin(alpha)
        y = cy - r * np.cos(alpha)
        h, w = self.shape
        inside = (theta <= np.pi / 2.0) & (x >= 0) & (x < w) & (y >= 0) & (y < h)
        return x, y, inside

    def solid_angle_density(self, dx: float, dy: float) -> np.ndarray:
        return self._density(*self._offsets(dx, dy))

    def _density(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """d(omega)/d(area) [sr px-2] at offsets (x, y) [px] from the centre; 0 beyond the horizon."""
        return self._radial_density(np.hypot(x, y))

    def _radial_density(self, r: np.ndarray) -> np.ndarray:
        """d(omega)/d(area) [sr px-2] at ``r`` [px] from the centre; 0 beyond the horizon circle."""
        radius = self.horizon_radius
        inside = r <= radius
        if self.mapping == "equisolid":
            return np.where(inside, 2.0 / radius**2, 0.0)
        k = 2.0 * radius / np.pi
        # sin(theta) / theta in float32 (relative error under 1e-6; float64's sine costs eight times as
        # much, and a megapixel frame's densities took 18 ms), over the whole array rather than gathered.
        theta = (np.minimum(r, radius) * (np.pi / (2.0 * radius))).astype(np.float32)
        with np.errstate(invalid="ignore", divide="ignore"):
            sinc = np.where(theta > np.float32(1e-6), np.sin(theta) / theta, np.float32(1.0))
        return np.where(inside, sinc.astype(np.float64) * (1.0 / (k * k)), 0.0)

    def solid_angles(self) -> np.ndarray:
        """Pixel solid angles [sr], integrated over 4x4 sub-positions so that rim pixels are partial."""
        return _solid_angles(self)

    def describe(self) -> dict[str, Any]:
        cx, cy = self.centre
        return {
            "projection": "fisheye",
            "mapping": self.mapping,
            "fisheye_cx": cx,
            "fisheye_cy": cy,
            "fisheye_radius": self.horizon_radius,
            "fisheye_rotation_deg": self.rotation_deg,
            "fisheye_flip_east_west": bool(self.flip_east_west),
        }
