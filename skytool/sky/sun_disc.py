"""The solar disc: Hosek-Wilkie solar radiance with limb darkening, integrated over the visible disc.

The disc is sampled on rings of equal angular width around the sun direction; every sample carries the
exact solid angle of its ring segment. Summing radiance times solid angle gives the direct normal
irradiance of the visible disc (the part below the horizon is hidden by the ground), and splatting the
samples into pixels keeps that sum exact at any image resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from skytool.geometry.frames import angles_from_direction
from skytool.sky.colour import into_gamut
from skytool.sky.hosek_wilkie2012 import SOLAR_RADIUS_RAD, solar_band_to_rgb, solar_direct_spectral


@dataclass(frozen=True)
class DiscSamples:
    directions: np.ndarray  # (N, 3) unit vectors
    solid_angles: np.ndarray  # (N,) [sr]
    radiance: np.ndarray  # (N, 3) direct solar radiance in model units

    @property
    def irradiance(self) -> np.ndarray:
        """Direct normal irradiance of the visible disc, per channel: sum of L d(omega)."""
        return self.radiance.T @ self.solid_angles

    def horizontal_irradiance(self) -> np.ndarray:
        """Direct irradiance on a horizontal plane: sum of L cos(theta) d(omega)."""
        return self.radiance.T @ (self.solid_angles * np.maximum(self.directions[:, 2], 0.0))


def _basis(sun: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([0.0, 0.0, 1.0]) if abs(sun[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(helper, sun)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(sun, e1)


def disc_samples(
    sun_dir: np.ndarray,
    turbidity: float,
    solar_scale: float,
    n_rings: int = 48,
    radius_rad: float | None = None,
) -> DiscSamples:
    """Sample the solar disc on ``n_rings`` rings of ``4 n_rings`` segments each.

    ``solar_scale`` converts the Hosek radiometric units to the sky model's own (1 for Hosek).
    ``radius_rad`` (``--sun-size``) draws a disc of another angular radius with the same irradiance:
    the limb darkening is stretched over it and the radiance divided by the ratio of solid angles.
    """
    true_radius = float(SOLAR_RADIUS_RAD)
    radius = true_radius if radius_rad is None else float(radius_rad)
    sun = np.asarray(sun_dir, dtype=np.float64)
    sun = sun / np.linalg.norm(sun)
    n_seg = 4 * n_rings
    edges = np.linspace(0.0, radius, n_rings + 1)
    rho = 0.5 * (edges[:-1] + edges[1:])
    ring_sa = 2.0 * np.pi * (np.cos(edges[:-1]) - np.cos(edges[1:])) / n_seg
    psi = (np.arange(n_seg) + 0.5) / n_seg * 2.0 * np.pi
    e1, e2 = _basis(sun)
    r, p = np.meshgrid(rho, psi, indexing="ij")
    dirs = (
        np.cos(r)[..., None] * sun + (np.sin(r) * np.cos(p))[..., None] * e1 + (np.sin(r) * np.sin(p))[..., None] * e2
    ).reshape(-1, 3)
    theta, _ = angles_from_direction(dirs)
    spectral = solar_direct_spectral(turbidity, np.pi / 2.0 - theta, r.reshape(-1) * (true_radius / radius))
    # A sun near the horizon is redder than the sRGB primaries reach: its blue would be negative.
    radiance = into_gamut(spectral @ solar_band_to_rgb()) * solar_scale
    if radius != true_radius:
        radiance *= (1.0 - np.cos(true_radius)) / (1.0 - np.cos(radius))
    solid = np.broadcast_to(ring_sa[:, None], r.shape).reshape(-1)
    keep = np.any(radiance != 0.0, axis=1)
    return DiscSamples(dirs[keep], solid[keep].copy(), radiance[keep])


def rings_for_pixel(
    pixel_solid_angle: float, per_pixel: int = 16, max_rings: int = 400, radius_rad: float | None = None
) -> int:
    """Rings enough that every pixel covered by the disc receives about ``per_pixel`` samples."""
    disc = 2.0 * np.pi * (1.0 - np.cos(SOLAR_RADIUS_RAD if radius_rad is None else radius_rad))
    target = per_pixel * disc / max(pixel_solid_angle, 1e-30)
    return int(np.clip(np.ceil(np.sqrt(target / 4.0)), 48, max_rings))
