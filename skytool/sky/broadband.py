"""Broadband irradiance [W m-2] and illuminance [lx] from the visible-only sky models.

skytool's skies are tristimulus radiance (:data:`skytool.sky.colour.RADIANCE_UNITS`): their Y is the
integral of spectral radiance against the CIE photopic observer, so integrating Y over the sky gives
an exact illuminance (683 lm W-1 x Y irradiance) but not the broadband (300-4000 nm) irradiance that
pyranometers and pvlib report: the models stop at 720 nm, and half of the sun's energy lies beyond.

The broadband value is the Y irradiance times F = broadband / Y of a clear atmosphere, computed for the
direct beam and the diffuse sky separately with Bird & Riordan's SPECTRL2 (pvlib) over solar zenith
angle and turbidity (``data/broadband_spectrl2.npz``, made by ``data/make_broadband.py``). F is about
6.2-7 for the beam of a high sun (a luminous efficacy of 98-110 lm W-1), and 4.7-5.5 for the bluer
diffuse light (125-145 lm W-1). The near-infrared beyond the model is thus assumed to be a clear
atmosphere's: clouds are treated as grey. Near the horizon F grows without bound (the visible beam is
gone, the infrared is not), so broadband values for a sun below about 5 deg are estimates only.
"""

from __future__ import annotations

import functools
from importlib.resources import files

import numpy as np

from skytool.sky.colour import KM


@functools.cache
def _table() -> dict[str, np.ndarray]:
    with np.load(str(files("skytool.sky.data").joinpath("broadband_spectrl2.npz"))) as d:
        return {k: d[k] for k in d.files}


def _interpolate(values: np.ndarray, turbidity: float, zenith_deg: float) -> float:
    d = _table()
    t = float(np.clip(turbidity, d["turbidity"][0], d["turbidity"][-1]))
    z = float(np.clip(zenith_deg, d["zenith_deg"][0], d["zenith_deg"][-1]))
    logs = np.log(values)
    by_zenith = np.array([np.interp(z, d["zenith_deg"], row) for row in logs])
    return float(np.exp(np.interp(t, d["turbidity"], by_zenith)))


def atmosphere(turbidity: float) -> dict[str, float]:
    """The clear atmosphere of the broadband table at ``turbidity``: SPECTRL2's aerosol optical depth at
    500 nm and Angstrom exponent that match Hosek-Wilkie's beam, its water vapour [cm], ozone [atm-cm]
    and pressure [Pa]: what a pvlib user needs to build the same atmosphere."""
    d = _table()
    t = float(np.clip(turbidity, d["turbidity"][0], d["turbidity"][-1]))
    return {
        "aod500": float(np.interp(t, d["turbidity"], d["aod500"])),
        "alpha": float(np.interp(t, d["turbidity"], d["alpha"])),
        "precipitable_water_cm": float(d["precipitable_water_cm"]),
        "ozone_atm_cm": float(d["ozone_atm_cm"]),
        "pressure_pa": float(d["pressure_pa"]),
    }


def broadband_factors(sun_elevation_deg: float, turbidity: float) -> tuple[float, float]:
    """(direct, diffuse) ratios of broadband irradiance to Y irradiance for the sun and turbidity."""
    zenith = 90.0 - float(sun_elevation_deg)
    d = _table()
    return _interpolate(d["direct"], turbidity, zenith), _interpolate(d["diffuse"], turbidity, zenith)


def irradiance_summary(
    dni_y: float, dhi_y: float, sun_elevation_deg: float, turbidity: float, scale: float = 1.0
) -> dict[str, float]:
    """GHI, DNI and DHI [W m-2] and the illuminances [lx] of a sky whose Y irradiances [W m-2] are
    ``dni_y`` (beam, normal to it) and ``dhi_y`` (diffuse, on the horizontal); ``scale`` is the pixels'
    unit scale over tristimulus radiance (683 for photometric files), divided out first."""
    dni_y, dhi_y = dni_y / scale, dhi_y / scale
    f_dir, f_dif = broadband_factors(sun_elevation_deg, turbidity)
    cos_z = max(float(np.sin(np.radians(sun_elevation_deg))), 0.0)
    dni = dni_y * f_dir if cos_z > 0.0 else 0.0
    dhi = dhi_y * f_dif
    return {
        "ghi_w_m2": dni * cos_z + dhi,
        "dni_w_m2": dni,
        "dhi_w_m2": dhi,
        "global_horizontal_illuminance_lx": KM * (dni_y * cos_z + dhi_y),
        "direct_normal_illuminance_lx": KM * dni_y,
        "diffuse_horizontal_illuminance_lx": KM * dhi_y,
        "broadband_factor_direct": f_dir,
        "broadband_factor_diffuse": f_dif,
    }
