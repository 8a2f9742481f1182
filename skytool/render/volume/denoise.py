"""Denoising a cloud render with Intel Open Image Denoise (``pyoidn``), as an option.

Only the traced pixels are noisy: the rest are the analytic sky and ground, and keep their values.
The denoiser sees the whole image in HDR mode, without the solar disc (splatted afterwards, so that
its 10^5 x radiance cannot bleed), with an albedo guide that outlines the clouds: white where a
pixel's ray is stopped by cloud, the clear sky's colour (scaled to a largest channel of 1) where it
passes, mixed by the primary rays' transmittance T. The guide must not be black: OIDN divides the
colour by it, and a black guide (T itself was the guide until 2026-12-21) left the noise of dense cloud,
where T is 0, untouched. The distance to the first scattering is not a guide OIDN takes (its guides
are albedo and normal).
The denoiser also takes away the rare bright paths with the noise, and with them light; the
unbiased image's low frequencies are put back (a ratio of the two, smoothed over 4 px, scales the
denoised pixels). The unbiased image is kept beside the denoised one; how much the denoiser moved the
horizontal irradiance is measured and recorded.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from skytool.geometry.projection import Projection
from skytool.metrics import horizontal_irradiance, smooth_within
from skytool.photo.channels import channel_max
from skytool.sky.colour import LUMA

#: The scale [px] below which the denoiser may move light around, and the most it may scale a region.
ENERGY_SIGMA_PX, MAX_CORRECTION = 4.0, 2.0


def albedo_guide(transmittance: np.ndarray, clear: np.ndarray) -> np.ndarray:
    """OIDN's albedo (H, W, 3) float32 in [0, 1]: white cloud over the clear sky's colour, by transmittance."""
    t = np.clip(np.nan_to_num(transmittance, nan=1.0), 0.0, 1.0)[..., None].astype(np.float64)
    sky = np.maximum(np.nan_to_num(clear[..., :3].astype(np.float64), nan=0.0, posinf=0.0), 0.0)
    top = channel_max(sky)[..., None]
    chroma = np.where(top > 0.0, sky / np.where(top > 0.0, top, 1.0), 1.0)
    return np.ascontiguousarray(t * chroma + (1.0 - t), dtype=np.float32)


def denoise_clouds(
    pixels: np.ndarray, transmittance: np.ndarray, traced: np.ndarray, projection: Projection, clear: np.ndarray
) -> tuple[np.ndarray, dict[str, Any]]:
    """The denoised image (H, W, 3) float32 (untraced pixels unchanged) and what the denoiser did;
    ``clear`` is the clear-sky render under the clouds (its colour goes into the guide)."""
    import pyoidn

    color = np.ascontiguousarray(np.maximum(np.nan_to_num(pixels, nan=0.0, posinf=0.0), 0.0), dtype=np.float32)
    albedo = albedo_guide(transmittance, clear)
    clean = np.maximum(np.asarray(pyoidn.denoise(color, albedo, hdr=True, quality="high"), dtype=np.float64), 0.0)
    # Energy: the denoiser takes the rare bright paths away with the noise (-2.7 % of the irradiance at
    # 4 spp). The low frequencies of the unbiased image are put back: each traced pixel is scaled by the
    # ratio of the unbiased to the denoised luminance, both smoothed over the traced pixels (4 px).
    lum_u = smooth_within(color.astype(np.float64) @ LUMA.astype(np.float64), traced, ENERGY_SIGMA_PX)
    lum_d = smooth_within(clean @ LUMA.astype(np.float64), traced, ENERGY_SIGMA_PX)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.clip(np.where(lum_d > 0, lum_u / lum_d, 1.0), 1.0 / MAX_CORRECTION, MAX_CORRECTION)
    clean *= ratio[..., None]
    out = np.where(traced[..., None], clean, color).astype(np.float32)
    before = float(horizontal_irradiance(color, projection) @ LUMA)
    after = float(horizontal_irradiance(out, projection) @ LUMA)
    mask = traced
    cloud_before = float(horizontal_irradiance(color, projection, mask) @ LUMA)
    cloud_after = float(horizontal_irradiance(out, projection, mask) @ LUMA)
    info = {
        "cloud_denoised": True,
        "cloud_denoiser": f"Intel Open Image Denoise {_version()} (pyoidn), RT filter, HDR, high quality; "
        "albedo guide: white cloud over the clear sky's colour, by transmittance; traced pixels only; "
        "the unbiased light restored above 4 px",
        "cloud_denoise_irradiance_change": (after - before) / before if before > 0 else 0.0,
        "cloud_denoise_cloud_irradiance_change": (cloud_after - cloud_before) / cloud_before
        if cloud_before > 0
        else 0.0,
    }
    return out, info


def _version() -> str:
    try:
        from pyoidn.version import oidn_version

        return str(oidn_version)
    except ImportError:
        return "(version unknown)"
