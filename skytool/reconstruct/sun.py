"""The sun in the reconstruction: is the disc visible, what it measures through cirrus, the clear ray
to it among water clouds, and the sunlight's colour as the clouds show it."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from skytool.clouds.types import CIRRUS, LABEL_NAMES, cloud_type
from skytool.geometry.sun import SunPosition
from skytool.photo.image import GLARE_CORE_DEG, SkyImage, angle_to_sun
from skytool.reconstruct.earth import camera_z
from skytool.reconstruct.layout import Layout, layer_heights, path_length
from skytool.reconstruct.target import WorkTarget
from skytool.sky.colour import LUMA
from skytool.sky.hosek_wilkie2012 import SOLAR_RADIUS_RAD

#: A solar disc in the image is at least this many times the median sky (measured: visible suns
#: 1.3e3-2.6e6, suns behind cloud 1.3-18).
SUN_VISIBLE_RATIO = 200.0


def sun_visible(image: SkyImage) -> bool:
    """Whether the image shows the solar disc: a pixel within 1 deg of the sun that is saturated, or
    at least SUN_VISIBLE_RATIO times the median sky. A sun behind cloud, however bright the cloud
    around it, is not."""
    if image.sun is None or image.sun.elevation_deg <= 0:
        return False
    near = np.degrees(angle_to_sun(image.theta, image.phi, image.sun)) < 1.0
    if not near.any():
        return False
    if np.any(image.masks.get("saturated", np.zeros(image.shape, dtype=bool))[near]):
        return True
    lum = image.pixels @ LUMA
    sky = (image.theta < np.pi / 2) & ~image.masked
    median = float(np.median(lum[sky])) if sky.any() else 0.0
    return median > 0 and float(np.max(lum[near])) >= SUN_VISIBLE_RATIO * median


#: The disc's own light is summed within this angle of the sun [deg] (at least two pixels), against
#: the median of the ring from 1.5 to 3 times as far.
DISC_RADIUS_DEG = 1.0


def disc_transmittance(image: SkyImage, dni_luminance: float) -> float | None:
    """The share of the sunlight that the image's solar disc shows: its light above the sky around it,
    summed over its solid angle, over the direct normal luminance of the fitted clear sky.

    A disc seen through cirrus measures the cloud's transmittance towards the sun directly; the
    densities fitted around it (in the forward-scattering peak, at the masked glare's edge) do not
    (synthetic cirrus: the ring gave 0.59, the disc 0.48, the original 0.45). None where the disc is
    clipped (saturated), not in the image, or the sun below the horizon."""
    if image.sun is None or image.sun.elevation_deg <= 0 or not dni_luminance > 0:
        return None
    gamma = np.degrees(angle_to_sun(image.theta, image.phi, image.sun))
    omega = np.broadcast_to(image.projection.solid_angles(), image.shape)
    seen = ~image.masks.get("outside", np.zeros(image.shape, dtype=bool)) & np.all(np.isfinite(image.pixels), axis=-1)
    near = seen & (gamma < 3.0 * DISC_RADIUS_DEG)
    if not near.any():
        return None
    pitch = float(np.degrees(np.sqrt(np.median(omega[near]))))
    radius = max(DISC_RADIUS_DEG, 2.0 * pitch)
    core = seen & (gamma < radius)
    ring = seen & (gamma >= 1.5 * radius) & (gamma < 3.0 * radius)
    saturated = image.masks.get("saturated", np.zeros(image.shape, dtype=bool))
    if not core.any() or not ring.any() or np.any(saturated[gamma < radius]):
        return None
    lum = image.pixels @ LUMA
    disc = float(np.sum((lum[core] - np.median(lum[ring])) * omega[core]))
    return float(np.clip(disc / dni_luminance, 0.0, 1.0))


def clear_sun_ray(layout: Layout, sun: SunPosition) -> Layout:
    """The layout without the water-cloud voxels that the ray from the camera to a visible disc crosses.

    Water clouds do not let a disc through, so one seen among them is seen through a gap. The gap can
    be narrower than a work pixel: at 128 px across (2.8 deg) the pixel that holds the sun is often
    cloud, and its voxels covered the disc (synthetic stratocumulus at draft: 0.19 of the disc passed
    where the original passes all of it). A voxel goes when its centre lies within half its diagonal
    (and the disc's radius) of the ray; cirrus ones stay, for :func:`disc_core`."""
    d = np.asarray(sun.direction, dtype=np.float64)
    parts = []
    for part in layout.parts:
        ny, nx = part.shape[1:]
        k, rest = np.divmod(part.voxel_index, ny * nx)
        j, i = np.divmod(rest, nx)
        x = part.origin[0] + (i + 0.5) * part.voxel[0]
        y = part.origin[1] + (j + 0.5) * part.voxel[1]
        h = part.origin[2] + (k + 0.5) * part.voxel[2]
        z = camera_z(h, x * x + y * y)
        t = x * d[0] + y * d[1] + z * d[2]
        off = np.sqrt(np.maximum(x * x + y * y + z * z - t * t, 0.0))
        reach = 0.5 * math.sqrt(sum(v * v for v in part.voxel)) + t * math.tan(SOLAR_RADIUS_RAD)
        water = np.asarray(part.labels)[part.voxel_type] != CIRRUS
        keep = ~((t > 0) & (off < reach) & water)
        if keep.all():
            parts.append(part)
        elif keep.any():
            parts.append(replace(part, voxel_index=part.voxel_index[keep], voxel_pixel=part.voxel_pixel[keep],
                                 voxel_type=part.voxel_type[keep]))  # fmt: skip
    return replace(layout, parts=parts)


def disc_core(
    work: WorkTarget, layout: Layout, sun: SunPosition, transmittance: float | None
) -> tuple[np.ndarray, np.ndarray] | None:
    """The cirrus pixels of the volume around a visible disc (indices among the volume's cloud pixels),
    and the log-density for each that gives the sun's ray through the layer the measured
    ``transmittance``; None where there is no such pixel or no measurement.

    They are the masked core around the sun and the pixels within 1.5 pixels of it: the sun's ray
    crosses voxels whose centres lie up to about a pixel to its side, and these take the density of
    the pixel that they project onto (at 128 px across, a pixel is 2.8 deg, and often no centre lies
    within the core)."""
    if transmittance is None or work.filled is None or sun.elevation_deg <= 0:
        return None
    cloud = work.volume_cloud
    gamma = np.degrees(angle_to_sun(work.theta, work.phi, sun))
    pitch = 180.0 / work.projection.height  # a lat-long pixel's height [deg]
    near = gamma < max(GLARE_CORE_DEG, 1.5 * pitch)
    core = (cloud & near & (work.filled == CIRRUS))[cloud]
    if not core.any():
        return None
    lo, hi = layer_heights(CIRRUS)
    path = float(path_length(np.radians(sun.elevation_deg), hi - lo))
    tau = -math.log(max(transmittance, 1e-6))
    typical = cloud_type(LABEL_NAMES[CIRRUS]).extinction
    with np.errstate(divide="ignore"):
        u = np.log(tau / (typical * layout.slant[core] * path))
    return np.flatnonzero(core), np.clip(u, DISC_LOG_DENSITY_MIN, None)


#: The thinnest core of :func:`disc_core` (a disc that shows all of the sun): 1/400 of the typical cirrus.
DISC_LOG_DENSITY_MIN = -6.0


#: The sun's colour gains from the clouds are kept within this factor of the clear sky's.
SUN_COLOUR_RANGE = 2.0


def fit_sun_colour(full: np.ndarray, sky_only: np.ndarray, target: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Per-channel gains (3,) on the sunlight, of unit luminance, that bring the rendered cloud pixels
    (``full`` (N, 3), of which ``sky_only`` is the part lit by the sky) closest to ``target`` (N, 3).

    Clouds scatter all colours alike, so the colour of their sunlit part is the sunlight's as the camera
    saw it. Each pixel counts by ``weight`` over its target luminance squared: relative errors, so
    that the few bright pixels by the sun do not decide alone. Only the colour changes; the brightness
    is the densities' business."""
    sun = np.maximum(full - sky_only, 0.0)
    want = target - sky_only
    w = weight / np.maximum(target @ LUMA, 1e-9) ** 2
    den = np.sum(w[:, None] * sun**2, axis=0)
    if np.any(den <= 0):
        return np.ones(3)
    gain = np.sum(w[:, None] * sun * want, axis=0) / den
    mean_sun = np.sum(w[:, None] * sun, axis=0)
    gain = np.maximum(gain, 1e-6)
    gain *= float(mean_sun @ LUMA) / float((gain * mean_sun) @ LUMA)
    return np.clip(gain, 1.0 / SUN_COLOUR_RANGE, SUN_COLOUR_RANGE)
