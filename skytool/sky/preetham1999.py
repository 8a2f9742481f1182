"""Preetham, Shirley & Smits 1999 analytic daylight model (Perez Y, x, y -> XYZ -> linear sRGB).

Reference
---------
A. J. Preetham, P. Shirley, B. Smits, "A Practical Analytic Model for Daylight", SIGGRAPH 1999,
Appendix A.2, doi:10.1145/311535.311545.

Domain: turbidity [2, 10] (the fitted range; at lower turbidity the zenith luminance formula turns
negative for a high sun), solar elevation [0, 90] deg. The model's own output (``yxy``, ``xyz``) is
luminance-scaled XYZ in kcd m-2 (Y is luminance). ``radiance`` converts it to skytool's one quantity,
tristimulus radiance in W m-2 sr-1 (:data:`skytool.sky.colour.RADIANCE_UNITS`): XYZ x 1000 / 683, in
linear sRGB. That is a change of units, not a rescaling to match another model.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from skytool.errors import check_range
from skytool.sky.colour import KM, RADIANCE_UNITS, xyz_to_srgb

TURBIDITY_RANGE = (2.0, 10.0)
ELEVATION_RANGE_DEG = (0.0, 90.0)
UNITS = RADIANCE_UNITS
#: Tristimulus radiance [W m-2 sr-1] per kcd m-2 of the model's luminance-scaled XYZ.
KCD_TO_RADIANCE = 1000.0 / KM

# Perez coefficients A..E as slope * T + intercept, per channel Y, x, y (paper Appendix A.2).
_PEREZ_SLOPE = np.array(
    [
        [0.1787, -0.3554, -0.0227, 0.1206, -0.0670],
        [-0.0193, -0.0665, -0.0004, -0.0641, -0.0033],
        [-0.0167, -0.0950, -0.0079, -0.0441, -0.0109],
    ]
)
_PEREZ_INTERCEPT = np.array(
    [
        [-1.4630, 0.4275, 5.3251, -2.5771, 0.3703],
        [-0.2592, 0.0008, 0.2125, -0.8989, 0.0452],
        [-0.2608, 0.0092, 0.2102, -1.6537, 0.0529],
    ]
)
_MX = np.array(
    [
        [0.00166, -0.00375, 0.00209, 0.0],
        [-0.02903, 0.06377, -0.03202, 0.00394],
        [0.11693, -0.21196, 0.06052, 0.25886],
    ]
)
_MY = np.array(
    [
        [0.00275, -0.00610, 0.00317, 0.0],
        [-0.04214, 0.08970, -0.04153, 0.00516],
        [0.15346, -0.26756, 0.06670, 0.26688],
    ]
)


def perez_coefficients(turbidity: float) -> np.ndarray:
    """(3, 5) Perez A..E for the Y, x and y channels."""
    return _PEREZ_SLOPE * turbidity + _PEREZ_INTERCEPT


def zenith_values(turbidity: float, sun_zenith_rad: float) -> np.ndarray:
    """Zenith luminance Y_z [kcd m-2] and chromaticity x_z, y_z."""
    chi = (4.0 / 9.0 - turbidity / 120.0) * (np.pi - 2.0 * sun_zenith_rad)
    yz = (4.0453 * turbidity - 4.9710) * np.tan(chi) - 0.2155 * turbidity + 2.4192
    tv = np.array([turbidity**2, turbidity, 1.0])
    sv = np.array([sun_zenith_rad**3, sun_zenith_rad**2, sun_zenith_rad, 1.0])
    return np.array([yz, tv @ _MX @ sv, tv @ _MY @ sv])


def _perez(
    coef: np.ndarray, cos_theta: np.ndarray | float, gamma: np.ndarray | float, cos_gamma: np.ndarray | float
) -> np.ndarray:
    a, b, c, d, e = coef
    with np.errstate(divide="ignore"):
        # B < 0 over the whole domain, so exp(B / 0) = 0 at the horizon rather than overflowing.
        horizon = 1.0 + a * np.exp(b / cos_theta)
    return horizon * (1.0 + c * np.exp(d * gamma) + e * cos_gamma * cos_gamma)


class Preetham1999:
    """One Preetham sky state: ``radiance`` returns linear sRGB tristimulus radiance [W m-2 sr-1],
    ``yxy`` and ``xyz`` the model's own output [kcd m-2].

    Parameters
    ----------
    turbidity
        [2, 10].
    sun_elevation_deg
        Solar elevation [deg], [0, 90].
    albedo
        Ground albedo [0, 1]: Preetham's sky does not depend on it; it lights a Lambertian ground.
    """

    name = "preetham"
    units = UNITS
    solar_scale = 1.0  # the solar disc is Hosek-Wilkie's, already in the common quantity

    def __init__(self, turbidity: float, sun_elevation_deg: float, albedo: float = 0.0) -> None:
        self.turbidity = check_range("turbidity", turbidity, *TURBIDITY_RANGE, model="preetham")
        self.sun_elevation_deg = check_range(
            "sun_elevation", sun_elevation_deg, *ELEVATION_RANGE_DEG, model="preetham (sun above the horizon)"
        )
        self.albedo = check_range("albedo", albedo, 0.0, 1.0, model="preetham")
        self.sun_zenith = float(np.radians(90.0 - self.sun_elevation_deg))
        self.perez = perez_coefficients(self.turbidity)
        self.zenith = zenith_values(self.turbidity, self.sun_zenith)
        theta_s = self.sun_zenith
        self.norm = np.array(
            [float(_perez(p, np.float64(1.0), np.float64(theta_s), np.float64(np.cos(theta_s)))) for p in self.perez]
        )

    def params(self) -> dict[str, Any]:
        return {"model": "preetham", "turbidity": self.turbidity, "albedo": self.albedo}

    def yxy(self, cos_theta: np.ndarray | float, cos_gamma: np.ndarray | float) -> np.ndarray:
        """Luminance Y [kcd m-2] and chromaticity x, y as (..., 3)."""
        ct = np.maximum(np.asarray(cos_theta, dtype=np.float64), 0.0)
        cg = np.clip(np.asarray(cos_gamma, dtype=np.float64), -1.0, 1.0)
        gamma = np.arccos(cg)
        out = np.empty((*np.broadcast_shapes(ct.shape, cg.shape), 3))
        for i in range(3):
            out[..., i] = self.zenith[i] * _perez(self.perez[i], ct, gamma, cg) / self.norm[i]
        return out

    def xyz(self, cos_theta: np.ndarray | float, cos_gamma: np.ndarray | float) -> np.ndarray:
        """CIE XYZ [kcd m-2] as (..., 3)."""
        v = self.yxy(cos_theta, cos_gamma)
        big_y, x, y = v[..., 0], v[..., 1], v[..., 2]
        return np.stack([x / y * big_y, big_y, (1.0 - x - y) / y * big_y], axis=-1)

    def radiance(self, cos_theta: np.ndarray | float, cos_gamma: np.ndarray | float) -> np.ndarray:
        """Linear sRGB tristimulus radiance [W m-2 sr-1] as (..., 3)."""
        return xyz_to_srgb(self.xyz(cos_theta, cos_gamma)) * KCD_TO_RADIANCE
