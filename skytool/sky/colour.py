"""Colour conversions: spectra to CIE 1931 XYZ, and XYZ to linear sRGB (D65)."""

from __future__ import annotations

import functools
from importlib.resources import files

import numpy as np

#: CIE XYZ to linear sRGB (IEC 61966-2-1, D65 white), as used in the Preetham reference table.
XYZ_TO_SRGB = np.array(
    [
        [3.2404542, -1.5371385, -0.4985314],
        [-0.9692660, 1.8760108, 0.0415560],
        [0.0556434, -0.2040259, 1.0572252],
    ]
)

#: Rec. 709 / sRGB luminance weights of linear RGB (Y of the XYZ_TO_SRGB primaries).
LUMA = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)

#: Luminous efficacy [lm W-1] that turns the radiometric CIE Y integral into luminance.
KM = 683.0

#: The one radiometric quantity of every skytool sky, cloud and ground pixel (docs/how-it-works.md,
#: "Units"): the CIE 1931 tristimulus integrals of spectral radiance, X = integral of L(lambda)
#: xbar(lambda) d lambda (and Y, Z), in linear sRGB primaries. They are in W m-2 sr-1, not per nm:
#: the per-nm spectrum is integrated against the observer. Y = LUMA . rgb, and luminance = KM Y.
RADIANCE_UNITS = "W m-2 sr-1 (tristimulus radiance: CIE 1931 X,Y,Z integrals of L_lambda, linear sRGB); cd m-2 = 683 Y"
#: The same pixels times KM (``--units photometric``): Y is luminance.
PHOTOMETRIC_UNITS = "cd m-2 (photometric: 683 x tristimulus radiance, linear sRGB); Y = LUMA . rgb is luminance"
#: Scale of each unit system over RADIANCE_UNITS.
UNIT_SCALES = {"radiometric": 1.0, "photometric": KM}
UNIT_LABELS = {"radiometric": RADIANCE_UNITS, "photometric": PHOTOMETRIC_UNITS}


@functools.cache
def cie1931_cmf() -> tuple[np.ndarray, np.ndarray]:
    """CIE 1931 2-degree colour-matching functions: wavelengths [nm] (471,) and (471, 3) x̄ȳz̄."""
    path = files("skytool.sky.data").joinpath("cie1931_2deg_cmf_1nm.csv")
    table = np.loadtxt(str(path), delimiter=",", comments="#", skiprows=2)
    return table[:, 0], table[:, 1:]


@functools.cache
def band_to_xyz_matrix(band_start_nm: float = 320.0, band_step_nm: float = 40.0, n_bands: int = 11) -> np.ndarray:
    """(n_bands, 3) matrix W with XYZ = S @ W for a spectrum S sampled at regular bands.

    Between band centres the spectrum is linear (as the Hosek-Wilkie spectral model interpolates it) and
    outside the bands it is 0; the integral against the CMFs uses their 1 nm table.
    """
    wl, cmf = cie1931_cmf()
    pos = (wl - band_start_nm) / band_step_nm
    weights = np.zeros((n_bands, wl.size))
    inside = (pos >= 0) & (pos <= n_bands - 1)
    lo = np.clip(np.floor(pos).astype(int), 0, n_bands - 2)
    frac = pos - lo
    cols = np.nonzero(inside)[0]
    weights[lo[cols], cols] += 1.0 - frac[cols]
    weights[lo[cols] + 1, cols] += frac[cols]
    return weights @ cmf  # 1 nm steps: the sum is the integral


def xyz_to_srgb(xyz: np.ndarray) -> np.ndarray:
    """Linear sRGB of CIE XYZ values (..., 3)."""
    return np.asarray(xyz) @ XYZ_TO_SRGB.T


def into_gamut(rgb: np.ndarray) -> np.ndarray:
    """Linear sRGB colours (..., 3) brought into the gamut: a colour with a negative channel (the very
    red light of a sun near the horizon, whose spectrum lies outside the sRGB primaries) is moved
    towards the grey of its own luminance until its smallest channel is 0. Its luminance is kept; a
    colour of negative luminance becomes black. Colours inside the gamut are returned unchanged."""
    rgb = np.asarray(rgb, dtype=np.float64)
    y = np.maximum(rgb @ LUMA.astype(np.float64), 0.0)[..., None]
    low = rgb.min(axis=-1, keepdims=True)
    out = rgb.copy()
    outside = low < 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(outside, y / np.maximum(y - low, 1e-300), 1.0)
    out = np.where(outside, y + t * (rgb - y), rgb)
    return np.maximum(out, 0.0)  # rounding can leave -1e-17
