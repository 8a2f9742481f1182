"""Hosek-Wilkie 2012 sky-dome model with the 2013 solar radiance function.

References
----------
L. Hosek, A. Wilkie, "An Analytic Model for Full Spectral Sky-Dome Radiance", ACM TOG 31(4), 2012,
doi:10.1145/2185520.2185591. L. Hosek, A. Wilkie, "Adding a Solar-Radiance Function to the Hosek-Wilkie
Skylight Model", IEEE CG&A 33(3), 2013, doi:10.1109/MCG.2013.18. Coefficients: the 1.4a sample
implementation (see ``skytool/sky/data/PROVENANCE.md``).

Domain: turbidity [1, 10], ground albedo [0, 1], solar elevation [0, 90] deg. Output: the 11-band
spectral radiance (320..720 nm) in W m-2 sr-1 nm-1, or its CIE 1931 tristimulus integrals (XYZ, or
linear sRGB of them) in W m-2 sr-1: the RGB and XYZ datasets were fitted to the spectral model
integrated against the observer, so their Y times 683 is luminance in cd m-2 (tested to 1 %).
"""

from __future__ import annotations

import functools
from importlib.resources import files
from typing import Any

import numpy as np

from skytool.errors import check_range
from skytool.sky.colour import RADIANCE_UNITS, band_to_xyz_matrix, xyz_to_srgb

TURBIDITY_RANGE = (1.0, 10.0)
ALBEDO_RANGE = (0.0, 1.0)
ELEVATION_RANGE_DEG = (0.0, 90.0)
SOLAR_RADIUS_RAD = np.radians(0.255)
WAVELENGTHS_NM = np.arange(320.0, 721.0, 40.0)
_BERNSTEIN5 = np.array([1.0, 5.0, 10.0, 10.0, 5.0, 1.0])


@functools.cache
def _data() -> dict[str, np.ndarray]:
    root = files("skytool.sky.data")
    out: dict[str, np.ndarray] = {}
    for name in ("hosek_wilkie_coeffs_rgb_xyz.npz", "hosek_wilkie_coeffs_spectral.npz"):
        with np.load(str(root.joinpath(name))) as d:
            out.update({k: d[k] for k in d.files})
    return out


def _datasets(channels: str) -> tuple[np.ndarray, np.ndarray]:
    d = _data()
    if channels == "rgb":
        return d["datasets_rgb"], d["datasets_rgb_rad"]
    if channels == "xyz":
        return d["datasets_xyz"], d["datasets_xyz_rad"]
    if channels == "spectral":
        return d["datasets_spectral"], d["datasets_spectral_rad"]
    raise ValueError(f"channels must be rgb, xyz or spectral, got {channels!r}")


def cook(dataset: np.ndarray, turbidity: float, albedo: float, elevation_rad: float) -> np.ndarray:
    """Blend a coefficient dataset (nch, 2, 10, 6, ...) to (nch, ...) for one sky state.

    Quintic Bezier in the warped elevation (eta / (pi/2))^(1/3), linear in turbidity and albedo.
    """
    x = (elevation_rad / (np.pi / 2.0)) ** (1.0 / 3.0)
    k = np.arange(6)
    weights = _BERNSTEIN5 * (1.0 - x) ** (5 - k) * x**k
    t_low = int(turbidity)
    frac = turbidity - t_low

    def at(a: int, t: int) -> np.ndarray:
        return np.tensordot(weights, dataset[:, a, t - 1], axes=([0], [1]))

    value = (1.0 - albedo) * (1.0 - frac) * at(0, t_low) + albedo * (1.0 - frac) * at(1, t_low)
    if t_low < 10:
        value = value + (1.0 - albedo) * frac * at(0, t_low + 1) + albedo * frac * at(1, t_low + 1)
    return value


class HosekWilkie2012:
    """One Hosek-Wilkie sky state.

    Parameters
    ----------
    turbidity
        Linke-style turbidity, [1, 10].
    albedo
        Ground albedo, [0, 1].
    sun_elevation_deg
        Solar elevation [deg], [0, 90].
    channels
        ``"rgb"`` (linear sRGB), ``"xyz"`` (CIE 1931) or ``"spectral"`` (11 bands, 320..720 nm).

    Examples
    --------
    >>> sky = HosekWilkie2012(3.0, 0.3, 45.0)
    >>> sky.radiance(1.0, np.cos(np.radians(45.0))).round(4)
    array([2.5353, 4.4319, 8.9771])
    """

    name = "hosek"
    solar_scale = 1.0  # model units per Hosek radiometric unit

    @property
    def units(self) -> str:
        if self.channels == "spectral":
            return "W m-2 sr-1 nm-1 (spectral radiance, 11 bands 320..720 nm)"
        return RADIANCE_UNITS.replace("linear sRGB", "CIE XYZ") if self.channels == "xyz" else RADIANCE_UNITS

    def __init__(self, turbidity: float, albedo: float, sun_elevation_deg: float, channels: str = "rgb") -> None:
        self.turbidity = check_range("turbidity", turbidity, *TURBIDITY_RANGE, model="hosek")
        self.albedo = check_range("albedo", albedo, *ALBEDO_RANGE, model="hosek")
        self.sun_elevation_deg = check_range(
            "sun_elevation", sun_elevation_deg, *ELEVATION_RANGE_DEG, model="hosek (sun above the horizon)"
        )
        self.channels = channels
        dataset, rad = _datasets(channels)
        elevation = float(np.radians(self.sun_elevation_deg))
        self.coeffs = cook(dataset, self.turbidity, self.albedo, elevation)  # (nch, 9)
        self.scales = cook(rad, self.turbidity, self.albedo, elevation)  # (nch,)

    def params(self) -> dict[str, Any]:
        return {"model": "hosek", "turbidity": self.turbidity, "albedo": self.albedo, "channels": self.channels}

    def radiance(self, cos_theta: np.ndarray | float, cos_gamma: np.ndarray | float) -> np.ndarray:
        """Sky-dome radiance (..., nch) for view zenith cosines and view-sun cosines (broadcast).

        Views below the horizon are evaluated at the horizon (cos theta clamped to 0). Arrays that
        depend on theta only, such as a lat-long image's (H, 1) column, are worked on at that size.
        """
        ct = np.maximum(np.asarray(cos_theta, dtype=np.float64), 0.0)
        cg = np.clip(np.asarray(cos_gamma, dtype=np.float64), -1.0, 1.0)
        gamma = np.arccos(cg)
        cg2 = cg * cg
        mie_num = 1.0 + cg2
        sqrt_ct = np.sqrt(ct)
        inv_ct = 1.0 / (ct + 0.01)
        shape = np.broadcast_shapes(ct.shape, cg.shape)
        out = np.empty((*shape, len(self.scales)))
        for i, (c, scale) in enumerate(zip(self.coeffs, self.scales, strict=True)):
            zenith = (1.0 + c[0] * np.exp(c[1] * inv_ct)) * scale
            t = (1.0 + c[8] * c[8]) - (2.0 * c[8]) * cg
            mie = mie_num / (t * np.sqrt(t))
            value = np.exp(c[4] * gamma)
            value *= c[3]
            value += c[2]
            value += c[5] * cg2
            value += c[6] * mie
            value += c[7] * sqrt_ct
            value *= zenith
            out[..., i] = value
        return out


def solar_direct_spectral(turbidity: float, view_elevation_rad: np.ndarray, gamma_rad: np.ndarray) -> np.ndarray:
    """Direct solar radiance (..., 11) [W m-2 sr-1 nm-1] at the 11 bands, with limb darkening.

    The spectrum is the piecewise cubic in the *view* elevation, linear in turbidity; it is 0 outside
    the solar disc (radius 0.255 deg), below the horizon, and near the antisolar point (cos gamma <= 0).
    """
    turbidity = check_range("turbidity", turbidity, *TURBIDITY_RANGE, model="the solar disc")
    d = _data()
    solar = d["solar_datasets"]  # (11, 10, 45, 4), highest power first
    limb = d["limb_darkening"]  # (11, 6)
    elev = np.asarray(view_elevation_rad, dtype=np.float64)
    gamma = np.asarray(gamma_rad, dtype=np.float64)
    elev, gamma = np.broadcast_arrays(elev, gamma)
    t_low = int(turbidity) - 1
    frac = turbidity - (t_low + 1)
    if t_low == 9:
        t_low, frac = 8, 1.0
    e = np.maximum(elev, 0.0)
    pieces = solar.shape[2]
    pos = np.minimum((np.cbrt(2.0 * e / np.pi) * pieces).astype(int), pieces - 1)
    x = e - (pos / pieces) ** 3 * (np.pi / 2.0)

    def cubic(t: int) -> np.ndarray:
        c = solar[:, t][:, pos]  # (11, ..., 4)
        c = np.moveaxis(c, 0, -2)  # (..., 11, 4)
        xx = x[..., None]
        return ((c[..., 0] * xx + c[..., 1]) * xx + c[..., 2]) * xx + c[..., 3]

    direct = (1.0 - frac) * cubic(t_low) + frac * cubic(t_low + 1)
    sin_ratio = np.sin(gamma) / np.sin(SOLAR_RADIUS_RAD)
    sc2 = 1.0 - sin_ratio * sin_ratio
    inside = (sc2 > 0.0) & (np.cos(gamma) > 0.0) & (elev >= 0.0)
    mu = np.sqrt(np.where(inside, sc2, 0.0))[..., None]
    darkening = np.zeros((*mu.shape[:-1], limb.shape[0]))
    for j in range(limb.shape[1] - 1, -1, -1):  # Horner in mu
        darkening = darkening * mu + limb[:, j]
    return np.where(inside[..., None], direct * darkening, 0.0)


@functools.cache
def solar_band_to_rgb() -> np.ndarray:
    """(11, 3) matrix turning the 11-band spectrum into linear sRGB on the radiometric scale."""
    return xyz_to_srgb(band_to_xyz_matrix())
