"""Regenerate ``broadband_spectrl2.npz``: broadband over CIE-Y irradiance ratios of a clear atmosphere.

Run ``python -m skytool.sky.data.make_broadband`` (needs pvlib). The table gives, for the direct beam
(DNI) and the diffuse sky (DHI) separately, F = integral of E(lambda) d lambda over 300-4000 nm divided by
the integral of E(lambda) ybar(lambda) d lambda (CIE 1931), from Bird & Riordan's SPECTRL2 spectral
model as pvlib implements it, over solar zenith angles and sky turbidities. skytool multiplies the
tristimulus Y irradiance of its visible-only models by F to report broadband W m-2, and by 683 for lux.

The atmosphere for a turbidity T is Hosek-Wilkie's own: the aerosol optical depth at 500 nm and the
Angstrom exponent whose SPECTRL2 beam transmittance best matches (least squares in log, bands 360-720
nm, sun 10-80 deg) the Hosek-Wilkie solar radiance over its extraterrestrial spectrum. Hosek-Wilkie's
turbidity is much cleaner than Preetham's formula (beta = 0.04608 T - 0.04586) would make it: at T = 3
an optical depth of about 0.06 at 500 nm, not 0.23. Water vapour 1.42 cm, ozone 0.34 atm-cm, sea-level
pressure, rural aerosol (SPECTRL2's defaults otherwise), Kasten 1966 air mass (the model's own). The
fitted optical depths are stored with the table, so that a pvlib user can build the same atmosphere.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

TURBIDITY = np.arange(1.0, 10.01, 0.5)
ZENITH_DEG = np.concatenate([np.arange(0.0, 85.0, 2.5), np.arange(85.0, 89.51, 0.5)])
PRECIPITABLE_WATER_CM = 1.42
OZONE_ATM_CM = 0.34
PRESSURE_PA = 101325.0


FIT_ELEVATIONS_DEG = np.array([10.0, 15.0, 20.0, 30.0, 45.0, 60.0, 80.0])
ALPHAS = np.linspace(0.5, 2.5, 21)
AODS = np.exp(np.linspace(np.log(0.01), np.log(1.5), 50))


def _spectra(zenith_deg: np.ndarray, aod500: float, alpha: float) -> dict[str, np.ndarray]:
    import pvlib

    airmass = pvlib.atmosphere.get_relative_airmass(zenith_deg, model="kasten1966")
    return pvlib.spectrum.spectrl2(
        zenith_deg, zenith_deg, 0.0, 0.2, PRESSURE_PA, airmass, PRECIPITABLE_WATER_CM, OZONE_ATM_CM,
        aod500, dayofyear=1, alpha=alpha,
    )  # fmt: skip


def hosek_atmosphere(turbidity: float) -> tuple[float, float, float]:
    """(aod500, alpha, rms log error) of the SPECTRL2 aerosol that best matches Hosek-Wilkie's beam."""
    from skytool.sky.hosek_wilkie2012 import WAVELENGTHS_NM, _data, solar_direct_spectral

    outside = _data()["original_solar_radiance_table"]
    elev = np.radians(FIT_ELEVATIONS_DEG)
    hosek = solar_direct_spectral(turbidity, elev, np.zeros_like(elev)).T / outside[:, None]  # (11, n)
    zenith = 90.0 - FIT_ELEVATIONS_DEG
    best = (np.inf, 0.0, 0.0)
    for alpha in ALPHAS:
        for aod in AODS:
            s = _spectra(zenith, float(aod), float(alpha))
            trans = s["dni"] / s["dni_extra"]
            at = np.array([np.interp(WAVELENGTHS_NM, s["wavelength"], trans[:, k]) for k in range(zenith.size)]).T
            err = float(np.mean((np.log(at[1:]) - np.log(hosek[1:])) ** 2))
            if err < best[0]:
                best = (err, float(aod), float(alpha))
    return best[1], best[2], float(np.sqrt(best[0]))


def ratios(turbidity: float, zenith_deg: np.ndarray, aod500: float, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """(direct, diffuse) broadband / CIE-Y ratios at the zenith angles, for one atmosphere."""
    from skytool.sky.colour import cie1931_cmf

    spectra = _spectra(zenith_deg, aod500, alpha)
    wl = spectra["wavelength"]
    cmf_wl, cmf = cie1931_cmf()
    ybar = np.interp(wl, cmf_wl, cmf[:, 1], left=0.0, right=0.0)[:, None]
    out = []
    for key in ("dni", "dhi"):
        e = np.asarray(spectra[key], dtype=np.float64)
        out.append(np.trapezoid(e, wl, axis=0) / np.trapezoid(e * ybar, wl, axis=0))
    return out[0], out[1]


def main() -> None:
    direct = np.empty((TURBIDITY.size, ZENITH_DEG.size))
    diffuse = np.empty_like(direct)
    atmosphere = np.empty((TURBIDITY.size, 3))
    for i, t in enumerate(TURBIDITY):
        atmosphere[i] = hosek_atmosphere(float(t))
        direct[i], diffuse[i] = ratios(float(t), ZENITH_DEG, atmosphere[i, 0], atmosphere[i, 1])
        print(f"T {t:4.1f}: aod500 {atmosphere[i, 0]:.3f} alpha {atmosphere[i, 1]:.2f} rms log {atmosphere[i, 2]:.3f}")
    path = Path(__file__).with_name("broadband_spectrl2.npz")
    np.savez_compressed(
        path, turbidity=TURBIDITY, zenith_deg=ZENITH_DEG, direct=direct, diffuse=diffuse,
        aod500=atmosphere[:, 0], alpha=atmosphere[:, 1], fit_rms_log=atmosphere[:, 2],
        precipitable_water_cm=PRECIPITABLE_WATER_CM, ozone_atm_cm=OZONE_ATM_CM, pressure_pa=PRESSURE_PA,
    )  # fmt: skip
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
