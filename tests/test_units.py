"""One radiometric quantity for every sky, checked against each model's own paper and against pvlib.

Skies are tristimulus radiance [W m-2 sr-1] (CIE 1931 integrals of spectral radiance, linear sRGB):
683 Y is luminance in cd m-2. The checks here are independent of skytool's own conversions: the CIE
integrals are done in the test from the observer's table, the Preetham zenith formula is written out
from the paper, and the clear-sky irradiance is pvlib's.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pvlib
import pytest
from conftest import REFERENCE_SLICE, invoke

from skytool.geometry import Fisheye, LatLong
from skytool.geometry.sun import sun_from_angles
from skytool.io.exr import read_image
from skytool.render.envmap import render_sky
from skytool.sky import make_sky, scaled_sky
from skytool.sky.broadband import atmosphere
from skytool.sky.colour import RADIANCE_UNITS, cie1931_cmf
from skytool.sky.hosek_wilkie2012 import HosekWilkie2012

LUMA = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709 luminance of linear sRGB (IEC 61966-2-1)
BANDS = np.arange(320.0, 721.0, 40.0)


def _run(runner, args: list[str]) -> None:
    res = invoke(runner, args)
    assert res.exit_code == 0, res.output


def cie_y(spectra: np.ndarray) -> np.ndarray:
    """Integral of spectra (..., 11) [per nm] against CIE ybar, the bands joined linearly, 1 nm steps."""
    wl, cmf = cie1931_cmf()
    basis = np.array([np.interp(wl, BANDS, np.eye(11)[k], left=0.0, right=0.0) for k in range(11)])
    return np.trapezoid((spectra @ basis) * cmf[:, 1], wl, axis=-1)


def hemisphere(n_theta: int = 48, n_phi: int = 96) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    edges = np.linspace(0.0, np.pi / 2.0, n_theta + 1)
    theta = 0.5 * (edges[:-1] + edges[1:])
    weight = (np.cos(edges[:-1]) - np.cos(edges[1:])) * np.cos(theta) * 2.0 * np.pi / n_phi
    phi = (np.arange(n_phi) + 0.5) / n_phi * 2.0 * np.pi
    t, p = np.meshgrid(theta, phi, indexing="ij")
    view = np.stack([np.sin(t) * np.sin(p), np.sin(t) * np.cos(p), np.cos(t)], axis=-1)
    return view, np.broadcast_to(weight[:, None], t.shape), t


def test_hosek_rgb_and_spectral_reference_tables_agree_in_luminance():
    """The original C implementation's RGB and spectral outputs (tests/data/reference) at the same
    directions: the RGB dataset is the spectral model integrated by the observer (median to 1 %)."""
    with np.load(REFERENCE_SLICE / "hosek_wilkie" / "reference_rgb.npz") as d:
        ratio = (d["rgb"] @ LUMA) / cie_y(d["spectral"])
    assert abs(np.median(ratio) - 1.0) < 0.01
    assert np.percentile(np.abs(ratio - 1.0), 90) < 0.04


def test_hosek_rgb_and_spectral_give_the_same_illuminance():
    """Horizontal illuminance of the RGB and the spectral variants, over turbidities 1.5-9 and suns
    from the horizon to the zenith: within 1 % on average, 2 % at worst (the RGB dataset's own fit)."""
    view, weight, theta = hemisphere()
    errors = []
    for turbidity, elevation in [(t, e) for t in (1.5, 3.0, 6.0, 9.0) for e in (0.5, 10.0, 30.0, 60.0, 89.5)]:
        e = np.radians(elevation)
        cos_gamma = view @ np.array([0.0, np.cos(e), np.sin(e)])
        rgb = HosekWilkie2012(turbidity, 0.3, elevation).radiance(np.cos(theta), cos_gamma) @ LUMA
        spec = cie_y(HosekWilkie2012(turbidity, 0.3, elevation, "spectral").radiance(np.cos(theta), cos_gamma))
        errors.append(np.sum(rgb * weight) / np.sum(spec * weight) - 1.0)
    assert abs(np.mean(errors)) < 0.01
    assert np.max(np.abs(errors)) < 0.02


def test_file_unit_label_is_the_tristimulus_quantity(tmp_path, runner):
    """The EXR says W m-2 sr-1 tristimulus radiance, and its zenith pixel is the spectral model's
    radiance integrated by the observer (to 1.5 %: the RGB fit at one direction)."""
    out = tmp_path / "sky.exr"
    _run(runner, ["render-envmap", "--sun-elevation", "40", "--projection", "fisheye", "--width", "101",
                  "--no-sun-disk", "-o", str(out)])  # fmt: skip
    img = read_image(out)
    assert img.metadata["units"] == RADIANCE_UNITS
    assert "W m-2 sr-1" in img.metadata["units"] and "nm-1" not in img.metadata["units"]
    zenith = img.pixels[50, 50, :3] @ LUMA
    spec = cie_y(HosekWilkie2012(3.0, 0.3, 40.0, "spectral").radiance(1.0, np.sin(np.radians(40.0))))
    assert zenith == pytest.approx(float(spec), rel=0.015)


def preetham_zenith_kcd(turbidity: float, sun_elevation_deg: float) -> float:
    """Preetham, Shirley & Smits 1999, Appendix A.2: the zenith luminance [kcd m-2]."""
    theta_s = np.radians(90.0 - sun_elevation_deg)
    chi = (4.0 / 9.0 - turbidity / 120.0) * (np.pi - 2.0 * theta_s)
    return (4.0453 * turbidity - 4.9710) * np.tan(chi) - 0.2155 * turbidity + 2.4192


@pytest.mark.parametrize(("turbidity", "elevation"), [(2.0, 10.0), (3.0, 45.0), (6.0, 70.0)])
def test_preetham_zenith_pixel_is_the_papers_zenith_luminance(tmp_path, runner, turbidity, elevation):
    out = tmp_path / "p.exr"
    _run(runner, ["render-envmap", "--model", "preetham", "--turbidity", str(turbidity), "--sun-elevation",
                  str(elevation), "--projection", "fisheye", "--width", "101", "--no-sun-disk", "--units",
                  "photometric", "-o", str(out)])  # fmt: skip
    img = read_image(out)
    assert img.metadata["units"].startswith("cd m-2")
    luminance = float(img.pixels[50, 50, :3] @ LUMA)
    assert luminance == pytest.approx(1000.0 * preetham_zenith_kcd(turbidity, elevation), rel=0.01)


def test_photometric_is_683_times_radiometric(tmp_path, runner):
    a, b = tmp_path / "a.exr", tmp_path / "b.exr"
    base = ["render-envmap", "--sun-elevation", "20", "--width", "64"]
    _run(runner, [*base, "-o", str(a)])
    _run(runner, [*base, "--units", "photometric", "-o", str(b)])
    np.testing.assert_allclose(read_image(b).pixels, 683.0 * read_image(a).pixels, rtol=1e-6)
    assert read_image(b).metadata["ghi_w_m2"] == pytest.approx(read_image(a).metadata["ghi_w_m2"])


def test_switching_model_changes_the_sky_not_its_scale():
    """Hosek and Preetham at the same sun: the same quantity, so their horizontal illuminances are of
    one size (Preetham's sky is brighter; never the 683x or 1000x of a unit mix-up)."""
    sun = sun_from_angles(45.0, 180.0)
    e = {}
    for model in ("hosek", "preetham"):
        sky = make_sky(model, turbidity=3.0, albedo=0.3, sun_elevation_deg=45.0)
        e[model] = render_sky(sky, LatLong(128), sun).metadata["diffuse_horizontal_illuminance_lx"]
    assert 0.5 < e["preetham"] / e["hosek"] < 2.5
    assert 5e3 < e["hosek"] < 4e4  # a clear sky's diffuse illuminance at 45 deg: 10-25 klx


def test_sky_and_sun_scales():
    sun = sun_from_angles(30.0, 90.0)
    sky = make_sky("hosek", turbidity=3.0, albedo=0.3, sun_elevation_deg=30.0)
    base = render_sky(sky, LatLong(64), sun)
    both = render_sky(scaled_sky(sky, 2.0, 0.5), LatLong(64), sun)
    assert both.metadata["dhi_w_m2"] == pytest.approx(2.0 * base.metadata["dhi_w_m2"], rel=1e-9)
    assert both.metadata["dni_w_m2"] == pytest.approx(0.5 * base.metadata["dni_w_m2"], rel=1e-9)
    assert both.metadata["model_params"]["sky_scale"] == 2.0


def _pvlib_day(lat: float, lon: float, tz: str) -> pd.DataFrame:
    times = pd.date_range("2026-06-21 04:00", "2026-06-21 21:00", freq="30min", tz=tz)
    pos = pvlib.solarposition.get_solarposition(times, lat, lon)
    return pos[pos.apparent_elevation > 15.0]


@pytest.mark.parametrize(("lat", "lon", "tz"), [(30.04, 31.24, "Africa/Cairo"), (60.17, 24.94, "Europe/Helsinki")])
def test_clear_sky_irradiance_against_pvlib_ineichen(lat, lon, tz):
    """GHI and DNI of Hosek-Wilkie (turbidity 3) over a day, against pvlib's Ineichen-Perez model in
    the same atmosphere: the aerosol that matches Hosek-Wilkie's own beam (stored with the broadband
    table), its Linke turbidity by Kasten 1996. Sun above 15 deg. GHI within 15 %. DNI within 20 %:
    Hosek-Wilkie's extraterrestrial sun is about 95 klx, against the 133.8 klx solar illuminance
    constant, so its beam is low by construction (docs/how-it-works.md, "Units")."""
    pos = _pvlib_day(lat, lon, tz)
    t = 3.0
    air = atmosphere(t)
    aod500, alpha = air["aod500"], air["alpha"]
    aod380 = aod500 * (0.38 / 0.5) ** -alpha
    am = pvlib.atmosphere.get_absolute_airmass(pvlib.atmosphere.get_relative_airmass(pos.apparent_zenith))
    linke = pvlib.atmosphere.kasten96_lt(am, air["precipitable_water_cm"],
                                         pvlib.atmosphere.bird_hulstrom80_aod_bb(aod380, aod500))  # fmt: skip
    ref = pvlib.clearsky.ineichen(
        pos.apparent_zenith, am, linke, dni_extra=pvlib.irradiance.get_extra_radiation(pos.index)
    )
    ours = []
    for _, row in pos.iterrows():
        el = float(row.apparent_elevation)
        sky = make_sky("hosek", turbidity=t, albedo=0.2, sun_elevation_deg=el)
        meta = render_sky(sky, LatLong(32), sun_from_angles(el, float(row.azimuth)), sun_disk=False).metadata
        ours.append((meta["ghi_w_m2"], meta["dni_w_m2"]))
    ghi, dni = np.array(ours).T
    assert np.max(np.abs(ghi / ref.ghi.to_numpy() - 1.0)) < 0.15
    assert np.max(np.abs(dni / ref.dni.to_numpy() - 1.0)) < 0.20


def test_a_series_writes_a_table_that_pvlib_reads(tmp_path, runner):
    """24 frames: one row each; pandas parses the times back unchanged and pvlib's solar position at
    them is the recorded one."""
    times = pd.date_range("2026-06-21 07:00", periods=24, freq="30min", tz="Africa/Cairo")
    spec = f"{times[0].isoformat()}/{times[-1].isoformat()}/PT30M"
    out = tmp_path / "f_##.exr"
    _run(runner, ["render-envmap", "--time", spec, "--lat", "30.04", "--lon", "31.24", "--width", "16",
                  "-o", str(out)])  # fmt: skip
    df = pd.read_csv(tmp_path / "f_irradiance.csv", index_col="time", parse_dates=True)
    assert len(df) == 24
    assert (df.index == times).all()
    pos = pvlib.solarposition.get_solarposition(df.index, 30.04, 31.24)
    np.testing.assert_allclose(df.sun_elevation_deg, pos.apparent_elevation, atol=1e-4)
    assert (df.ghi_w_m2 > 0).all()
    np.testing.assert_allclose(df.ghi_w_m2, df.dni_w_m2 * np.cos(np.radians(df.sun_zenith_deg)) + df.dhi_w_m2,
                               rtol=1e-4)  # fmt: skip


def test_fisheye_and_latlong_record_the_same_irradiance():
    sun = sun_from_angles(35.0, 100.0)
    sky = make_sky("hosek", turbidity=3.0, albedo=0.3, sun_elevation_deg=35.0)
    a = render_sky(sky, LatLong(64), sun).metadata
    b = render_sky(sky, Fisheye(65, 65), sun).metadata
    assert a["ghi_w_m2"] == pytest.approx(b["ghi_w_m2"], rel=1e-9)


def _stratus(sigma: float) -> object:
    """A uniform deck 1-1.4 km up, 40 km across, over the observer."""
    from skytool.clouds.types import TYPES
    from skytool.clouds.volume import CloudVolume

    ext = np.full((4, 8, 8), sigma, np.float32)
    return CloudVolume(ext, np.zeros(ext.shape, np.uint8), (-20000.0, -20000.0, 1000.0), (5000.0, 5000.0, 100.0),
                       [TYPES["stratocumulus"].optics()], curved=False)  # fmt: skip


@pytest.mark.parametrize("sun_disk", [True, False])
def test_clouds_shadow_the_ground_and_dim_the_recorded_direct_light(sun_disk):
    """A deck of optical depth 20 hides the sun: the recorded DNI is ~0, the ground is darker than the
    clear sky's, and GHI = DNI cos(z) + DHI still holds; an empty medium changes nothing."""
    from skytool.render.cloudy import render_cloudy
    from skytool.render.volume.render import CloudSettings

    sun = sun_from_angles(40.0, 180.0)
    sky = make_sky("hosek", turbidity=3.0, albedo=0.3, sun_elevation_deg=40.0)
    clear = render_sky(sky, LatLong(32), sun, ground="lambert", sun_disk=sun_disk).metadata
    dense = render_cloudy(sky, LatLong(32), sun, [_stratus(0.05)], CloudSettings(spp=4), ground="lambert",
                          sun_disk=sun_disk)  # fmt: skip
    m = dense.metadata
    assert m["sun_transmittance"] < 1e-6 and m["dni_w_m2"] < 1e-3 * clear["dni_w_m2"]
    assert m["ghi_w_m2"] < 0.5 * clear["ghi_w_m2"]
    shaded = np.dot(m["ground_radiance_rgb"], LUMA) / np.dot(clear["ground_radiance_rgb"], LUMA)
    assert 0.1 < shaded < 0.6  # the deck's diffuse light remains (two-stream: about 1 / (1 + 0.75 tau (1 - g)))
    np.testing.assert_allclose(dense.pixels[-1, 0], m["ground_radiance_rgb"], rtol=1e-5)
    cos_z = np.sin(np.radians(40.0))
    assert m["ghi_w_m2"] == pytest.approx(m["dni_w_m2"] * cos_z + m["dhi_w_m2"], rel=1e-9)
    empty = render_cloudy(sky, LatLong(32), sun, [_stratus(0.0)], CloudSettings(spp=4), ground="lambert",
                          sun_disk=sun_disk)  # fmt: skip
    assert empty.metadata["ghi_w_m2"] == pytest.approx(clear["ghi_w_m2"], rel=1e-12)


def test_thin_clouds_pass_part_of_the_sun():
    from skytool.render.cloudy import render_cloudy
    from skytool.render.volume.render import CloudSettings

    sun = sun_from_angles(60.0, 180.0)
    sky = make_sky("hosek", turbidity=3.0, albedo=0.3, sun_elevation_deg=60.0)
    clear = render_sky(sky, LatLong(32), sun).metadata
    m = render_cloudy(sky, LatLong(32), sun, [_stratus(0.002)], CloudSettings(spp=4)).metadata
    # optical depth 0.8 over the vertical, 0.8 / sin(60 deg) along the sun's ray (delta-scaled: more)
    assert 0.3 < m["sun_transmittance"] < 0.9
    assert m["dni_w_m2"] == pytest.approx(m["sun_transmittance"] * clear["dni_w_m2"], rel=1e-6)


@pytest.mark.parametrize("size", [0.1, 2.0, 10.0])
def test_sun_size_keeps_the_irradiance_and_widens_the_disc(size):
    from skytool.metrics import horizontal_irradiance

    sun = sun_from_angles(30.0, 90.0)
    sky = make_sky("hosek", turbidity=3.0, albedo=0.3, sun_elevation_deg=30.0)
    base = render_sky(sky, LatLong(512), sun)
    big = render_sky(scaled_sky(sky, sun_size_deg=size), LatLong(512), sun)
    assert big.metadata["dni_w_m2"] == pytest.approx(base.metadata["dni_w_m2"], rel=5e-3)
    e0 = horizontal_irradiance(base.pixels, LatLong(512))
    e1 = horizontal_irradiance(big.pixels, LatLong(512))
    np.testing.assert_allclose(e1, e0, rtol=0.01 if size < 5 else 0.03)  # a wide disc's cos varies over it
    level = 100.0 * float(np.median(base.pixels[:128] @ LUMA))
    lit = [int(np.sum(img.pixels[:128] @ LUMA > level)) for img in (base, big)]
    assert (lit[1] > lit[0]) == (size > 0.51)


def test_map_rotation_turns_the_map_not_the_sky(tmp_path, runner):
    """--rotation 90 puts east at the left edge: the map is the unrotated one rolled by a quarter, the
    sun pixel moves with it, and the recorded irradiance does not change."""
    a, b = tmp_path / "a.exr", tmp_path / "b.exr"
    base = ["render-envmap", "--sun-elevation", "30", "--sun-azimuth", "100", "--width", "128"]
    _run(runner, [*base, "-o", str(a)])
    _run(runner, [*base, "--rotation", "90", "-o", str(b)])
    ia, ib = read_image(a), read_image(b)
    np.testing.assert_allclose(ib.pixels, np.roll(ia.pixels, -32, axis=1), rtol=1e-5, atol=1e-6)
    assert ib.metadata["latlong_rotation_deg"] == 90.0
    assert ib.metadata["ghi_w_m2"] == pytest.approx(ia.metadata["ghi_w_m2"], rel=1e-9)
    from skytool.photo.image import projection_from_metadata

    proj = projection_from_metadata(ib.metadata, 128, 64)
    x, _, _ = proj.pixel_of(np.radians(60.0), np.radians(100.0))
    assert int(x) == int(np.argmax(ib.pixels[:32].sum(axis=(0, 2))))
