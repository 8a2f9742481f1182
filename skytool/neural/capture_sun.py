"""The sun in a captured sky: found where no metadata gives it, its disc and circumsolar glow left out
of the fit, and the capture's unknown exposure solved against a clear-sky model.

A real HDR capture (and a skytool render with its disc) holds a solar disc 10^4-10^6 times the sky
around it, usually clipped and bloomed by the lens. A per-pixel sky network cannot and should not fit
it: the fit then chases a few pixels, and the relative error is dominated by them. So the pixels
around the sun that rise far above the sky are found and a cone around them is left out of both the
training samples and the score; the report says how wide the cone is and how many pixels it held.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import ndimage

from skytool.geometry.frames import cos_angle_to
from skytool.geometry.sun import SunPosition
from skytool.photo.sun import detect_sun_position
from skytool.sky.colour import LUMA
from skytool.sky.skyfit import clear_candidates, fit_clear_sky

#: A pixel near the sun is "sun" (disc, bloom, strong aureole) when it is this many times the median sky
#: 10-20 deg from the sun; clear-sky models' own aureole stays under 2x there.
SUN_FACTOR = 4.0
#: The cone left out reaches past the last sun pixel by this much [deg], and is never narrower than
#: ``MIN_EXCLUSION_DEG``; a bright region is searched only within ``MAX_SEARCH_DEG`` of the sun.
MARGIN_DEG, MIN_EXCLUSION_DEG, MAX_SEARCH_DEG = 1.0, 1.5, 20.0


@dataclass
class SunExclusion:
    radius_deg: float  # the cone around the sun left out, 0 when nothing stands out
    pixels: int  # sky pixels inside it
    gamma_deg: np.ndarray  # (H, W) every pixel's angle from the sun [deg]

    @property
    def keep(self) -> np.ndarray:
        """(H, W) bool: the pixels outside the cone."""
        return self.gamma_deg > self.radius_deg if self.radius_deg > 0 else np.ones(self.gamma_deg.shape, bool)


def find_sun(rgb: np.ndarray, good: np.ndarray, theta: np.ndarray, phi: np.ndarray) -> SunPosition | None:
    """The sun of a capture without metadata: the brightest spot when it stands out from the sky."""
    return detect_sun_position(np.where(good, rgb @ LUMA, 0.0), good, theta, phi)


def gamma_deg(theta: np.ndarray, phi: np.ndarray, sun: SunPosition) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(cos_angle_to(theta, phi, sun.direction), -1.0, 1.0)))


def sun_exclusion(
    rgb: np.ndarray, good: np.ndarray, theta: np.ndarray, phi: np.ndarray, sun: SunPosition
) -> SunExclusion:
    """The cone around ``sun`` that holds the pixels standing out from the sky (see the module doc)."""
    gamma = np.broadcast_to(gamma_deg(theta, phi, sun), good.shape)
    lum = rgb @ LUMA
    ring = good & (gamma > 10.0) & (gamma < 20.0)
    if not ring.any():
        return SunExclusion(0.0, 0, gamma)
    level = float(np.median(lum[ring]))
    near = good & (gamma < MAX_SEARCH_DEG)
    bright = near & (lum > SUN_FACTOR * max(level, 1e-30))
    if not bright.any():
        return SunExclusion(0.0, 0, gamma)
    # The bright region that holds the sun (or comes closest to it): bright cloud elsewhere is kept.
    parts, n = ndimage.label(bright)
    closest = np.full(n + 1, np.inf)
    np.minimum.at(closest, parts[bright], gamma[bright])
    pick = int(np.argmin(closest[1:]) + 1)
    pixel_deg = 360.0 / good.shape[1]  # a lat-long pixel's width at the horizon
    if closest[pick] > max(3.0, 1.5 * pixel_deg):  # nothing bright at the sun itself
        return SunExclusion(0.0, 0, gamma)
    sun_px = parts == pick
    radius = max(float(gamma[sun_px].max()) + MARGIN_DEG, MIN_EXCLUSION_DEG)
    inside = good & (gamma <= radius)
    return SunExclusion(radius, int(inside.sum()), gamma)


def solve_exposure(
    rgb: np.ndarray, good: np.ndarray, theta: np.ndarray, phi: np.ndarray, sun: SunPosition, cut: SunExclusion
) -> tuple[float, dict[str, Any]]:
    """The capture's exposure: the scale of the Hosek-Wilkie clear sky fitted to its bluest pixels
    away from the sun (:func:`skytool.sky.skyfit.fit_clear_sky`). Dividing by it puts captures taken
    at unknown exposures on one scale, near Hosek-Wilkie's physical one."""
    keep = cut.keep
    candidates = clear_candidates(rgb, good & keep, np.radians(cut.gamma_deg))
    t = np.broadcast_to(theta, good.shape)
    p = np.broadcast_to(phi, good.shape)
    fit = fit_clear_sky(rgb, candidates, t, p, sun, valid=good & keep)
    return float(fit.scale), {"exposure_fit": fit.describe()}
