"""``skytool bench units``: the absolute scale of the sky models, as tables (docs/results.md).

Hosek-Wilkie against Preetham in horizontal illuminance at one turbidity, and Hosek-Wilkie's clear-sky
GHI, DNI and DHI over a day at two places against pvlib's Ineichen-Perez model in the same atmosphere.
"""

from __future__ import annotations

from typing import Any

from skytool.geometry import LatLong
from skytool.geometry.sun import sun_from_angles
from skytool.render.envmap import render_sky
from skytool.sky import make_sky
from skytool.sky.broadband import atmosphere

PLACES = (("Cairo", 30.04, 31.24, "Africa/Cairo"), ("Helsinki", 60.17, 24.94, "Europe/Helsinki"))


def _frame(model: str, turbidity: float, elevation: float, azimuth: float = 180.0) -> dict[str, Any]:
    sky = make_sky(model, turbidity=turbidity, albedo=0.2, sun_elevation_deg=elevation)
    return render_sky(sky, LatLong(64), sun_from_angles(elevation, azimuth), sun_disk=False).metadata


def model_ratio_rows(turbidity: float = 3.0) -> list[str]:
    rows = [
        "| sun elevation [deg] | Hosek diffuse [klx] | Preetham diffuse [klx] | Preetham / Hosek, diffuse "
        "| global [klx] H / P | ratio, global |",
        "|---|---|---|---|---|---|",
    ]
    for el in range(10, 81, 10):
        h, p = (_frame(m, turbidity, float(el)) for m in ("hosek", "preetham"))
        d = [x["diffuse_horizontal_illuminance_lx"] / 1e3 for x in (h, p)]
        g = [x["global_horizontal_illuminance_lx"] / 1e3 for x in (h, p)]
        rows.append(
            f"| {el} | {d[0]:.1f} | {d[1]:.1f} | {d[1] / d[0]:.2f} | {g[0]:.1f} / {g[1]:.1f} | {g[1] / g[0]:.2f} |"
        )
    return rows


def ineichen(times: Any, lat: float, lon: float, turbidity: float) -> tuple[Any, Any]:
    """pvlib's solar position and Ineichen-Perez clear sky at ``times``, in the atmosphere that matches
    Hosek-Wilkie's beam at ``turbidity`` (its Linke turbidity by Kasten 1996)."""
    import pvlib

    air = atmosphere(turbidity)
    aod500, alpha = air["aod500"], air["alpha"]
    aod380 = aod500 * (0.38 / 0.5) ** -alpha
    pos = pvlib.solarposition.get_solarposition(times, lat, lon)
    am = pvlib.atmosphere.get_absolute_airmass(pvlib.atmosphere.get_relative_airmass(pos.apparent_zenith))
    linke = pvlib.atmosphere.kasten96_lt(
        am, air["precipitable_water_cm"], pvlib.atmosphere.bird_hulstrom80_aod_bb(aod380, aod500)
    )
    dni_extra = pvlib.irradiance.get_extra_radiation(times)
    return pos, pvlib.clearsky.ineichen(pos.apparent_zenith, am, linke, dni_extra=dni_extra)


def pvlib_rows(turbidity: float = 3.0, min_elevation: float = 5.0) -> list[str]:
    import pandas as pd

    rows = []
    for name, lat, lon, tz in PLACES:
        times = pd.date_range("2026-06-21 04:00", "2026-06-21 21:00", freq="1h", tz=tz)
        pos, ref = ineichen(times, lat, lon, turbidity)
        rows += [f"\n{name} ({lat}, {lon}), 2026-06-21\n",
                 "| local time | sun [deg] | GHI skytool | GHI Ineichen | ratio | DNI skytool | DNI Ineichen | ratio "
                 "| DHI skytool | DHI Ineichen |", "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for t, row in pos.iterrows():
            el = float(row.apparent_elevation)
            if el <= min_elevation:
                continue
            m = _frame("hosek", turbidity, el, float(row.azimuth))
            g, d, s = float(ref.ghi[t]), float(ref.dni[t]), float(ref.dhi[t])
            rows.append(
                f"| {t:%H:%M} | {el:.1f} | {m['ghi_w_m2']:.0f} | {g:.0f} | {m['ghi_w_m2'] / g:.2f} | "
                f"{m['dni_w_m2']:.0f} | {d:.0f} | {m['dni_w_m2'] / d:.2f} | {m['dhi_w_m2']:.0f} | {s:.0f} |"
            )
    return rows


def run(turbidity: float = 3.0) -> None:
    print(f"Horizontal illuminance, turbidity {turbidity:g}:\n")
    print("\n".join(model_ratio_rows(turbidity)))
    print(f"\nClear-sky irradiance [W m-2], Hosek-Wilkie at turbidity {turbidity:g} against pvlib's Ineichen-Perez:")
    print("\n".join(pvlib_rows(turbidity)))
